#include "model/sage_model.h"

#include <ATen/CPUGeneratorImpl.h>

#include <sstream>

#include "engine/smoothing.h"
#include "model/engine_bridge.h"
#include "data/features.h"
#include "sage/error.h"

namespace sage::model {
namespace {

std::string shape_string(const torch::Tensor& t) {
  std::ostringstream out;
  out << t.sizes();
  return out.str();
}

torch::Tensor last_frames(const WindowPrediction& p) { return p.motion.select(1, -1); }

}  // namespace

int InferenceOptions::engine_threads() const { return threads > 0 ? threads : at::get_num_threads(); }

at::Generator make_generator(uint64_t seed) { return at::detail::createCPUGenerator(seed); }

torch::Tensor initial_latents(at::IntArrayRef shape, double sigma, c10::optional<at::Generator> generator,
                              const torch::TensorOptions& options) {
  const torch::TensorOptions floats = options.dtype(torch::kFloat);
  if (sigma == 0) return torch::zeros(shape, floats);
  return draw_normal(shape, generator, floats) * sigma;
}

std::optional<engine::NormalSource> engine_step_noise(const engine::ModelConfig& config,
                                                      c10::optional<at::Generator> generator) {
  if (!(config.diffusion.eta > 0)) return std::nullopt;
  return engine::NormalSource(
      uint64_t(torch::randint(int64_t(1) << 62, {1}, generator, torch::kLong).item<int64_t>()));
}

SageModelImpl::SageModelImpl(const engine::ModelConfig& config) : config_(config) {
  config.validate("model configuration");
  const int64_t sparse_joints = int64_t(config.sparse_joints.size());
  vqvae_upper =
      register_module("vqvae_upper", Vqvae(config.vqvae, int64_t(config.upper_joints.size()), sparse_joints));
  vqvae_lower =
      register_module("vqvae_lower", Vqvae(config.vqvae, int64_t(config.lower_joints.size()), sparse_joints));
  diffusion_upper = register_module("diffusion_upper", LatentDiffusion(config, /*lower=*/false));
  diffusion_lower = register_module("diffusion_lower", LatentDiffusion(config, /*lower=*/true));
  decoder = register_module("decoder", FullBodyDecoder(config));
  refiner = register_module("refiner", Refiner(config.motion_dim(), config.refiner));
}

torch::Device SageModelImpl::device() const { return parameters().front().device(); }

torch::Tensor SageModelImpl::initial_latent(int64_t batch, double sigma,
                                            c10::optional<at::Generator> generator) const {
  return initial_latents({batch, config_.latent_length(), config_.vqvae.latent_dim}, sigma, generator,
                         torch::TensorOptions().device(device()));
}

torch::Tensor SageModelImpl::joint_major(const torch::Tensor& sparse, int64_t frame_dims) const {
  const int64_t s = int64_t(config_.sparse_joints.size());
  torch::Tensor x = sparse.to(device(), torch::kFloat);
  if (x.dim() == frame_dims + 1 && x.size(-1) == s * 18) return data::sparse_to_joint_major(x);
  if (x.dim() == frame_dims + 2 && x.size(-2) == s && x.size(-1) == 18) return x;
  fail("sparse input", "expected (..., " + std::to_string(s * 18) + ") feature-major or (..., " +
                           std::to_string(s) + ", 18) joint-major with " + std::to_string(frame_dims) +
                           " leading dimension(s), got " + shape_string(sparse));
}

torch::Tensor SageModelImpl::window_batch(const torch::Tensor& windows) const {
  torch::Tensor sparse = joint_major(windows, 2);
  if (sparse.size(1) != config_.window)
    fail("sparse input",
         "expected windows of " + std::to_string(config_.window) + " frames, got " + shape_string(windows));
  return sparse;
}

const engine::Model& SageModelImpl::engine_model(engine::Backend backend) {
  std::vector<std::pair<const void*, int64_t>> stamp;
  for (const auto& p : parameters()) stamp.emplace_back(p.data_ptr(), p._version());
  if (!engine_ || engine_->backend() != backend || stamp != engine_stamp_) {
    engine_ = model::engine_model(*this, backend);
    engine_stamp_ = std::move(stamp);
  }
  return *engine_;
}

bool SageModelImpl::runs_on_engine(const InferenceOptions& options) const {
  if (options.backend == "libtorch") return false;
  engine::resolve_backend(options.backend, "backend");  // an unknown name fails on every device
  return device().is_cpu() && !is_training() && !torch::GradMode::is_enabled();
}

WindowPrediction SageModelImpl::predict_windows(const torch::Tensor& windows,
                                                const torch::Tensor& upper_start,
                                                const torch::Tensor& lower_start,
                                                c10::optional<at::Generator> step_noise) {
  torch::Tensor sparse = window_batch(windows);
  WindowPrediction out;
  out.upper_latent = diffusion_upper->sample(sparse, upper_start, {}, step_noise);
  out.lower_latent = diffusion_lower->sample(sparse, lower_start, out.upper_latent, step_noise);
  out.motion = decoder(out.upper_latent, out.lower_latent, sparse);
  return out;
}

RefinerOutput SageModelImpl::refine(const torch::Tensor& x, const torch::Tensor& hidden,
                                    const InferenceOptions& options) {
  if (!runs_on_engine(options)) return refiner(x, hidden);
  const engine::Model& engine = engine_model(engine::resolve_backend(options.backend, "backend"));
  return engine_refine(engine.refiner(), x, hidden, options.engine_threads());
}

WindowPrediction SageModelImpl::predict_windows(const torch::Tensor& windows,
                                                const InferenceOptions& options) {
  const double sigma = options.init_noise_sigma.value_or(config_.diffusion.init_noise_sigma);
  const int64_t batch = windows.size(0);
  torch::Tensor upper_start = initial_latent(batch, sigma, options.generator);
  torch::Tensor lower_start = initial_latent(batch, sigma, options.generator);
  if (!runs_on_engine(options)) return predict_windows(windows, upper_start, lower_start, options.generator);
  const engine::Model& engine = engine_model(engine::resolve_backend(options.backend, "backend"));
  std::optional<engine::NormalSource> step_noise = engine_step_noise(config_, options.generator);
  return engine_predict(engine, window_batch(windows), upper_start, lower_start,
                        step_noise ? &*step_noise : nullptr, options.engine_threads());
}

torch::Tensor sliding_windows(const torch::Tensor& sequence, int64_t window) {
  const int64_t T = sequence.size(0);
  std::vector<int64_t> repeats(sequence.dim(), 1);
  repeats[0] = window - 1;
  torch::Tensor padded = torch::cat({sequence.narrow(0, 0, 1).repeat(repeats), sequence}, 0);
  // unfold puts the window last: (T, ..., N) -> (T, N, ...).
  torch::Tensor windows = padded.unfold(0, window, 1);
  std::vector<int64_t> order{0, windows.dim() - 1};
  for (int64_t d = 1; d < windows.dim() - 1; ++d) order.push_back(d);
  return windows.permute(order).contiguous().narrow(0, 0, T);
}

torch::Tensor SageModelImpl::infer_unrefined(const torch::Tensor& sparse, const InferenceOptions& options) {
  if (is_training()) fail("inference", "the model is in training mode; call eval() first");
  std::vector<torch::Tensor> frames;
  {
    c10::InferenceMode guard;
    torch::Tensor sequence = joint_major(sparse, 1);
    if (sequence.size(0) == 0) fail("sparse input", "the sequence has no frames");
    torch::Tensor windows = sliding_windows(sequence, config_.window);
    const int64_t T = windows.size(0), step = std::max<int64_t>(1, options.batch_size);
    for (int64_t start = 0; start < T; start += step) {
      torch::Tensor batch = windows.narrow(0, start, std::min(step, T - start));
      frames.push_back(last_frames(predict_windows(batch, options)));
    }
  }
  // Concatenated outside inference mode: the result may feed training (the refiner's input).
  return torch::cat(frames, 0).to(sparse.device());
}

torch::Tensor SageModelImpl::infer_sequence(const torch::Tensor& sparse, const InferenceOptions& options) {
  torch::Tensor frames = infer_unrefined(sparse, options);
  if (refines(options)) {
    c10::InferenceMode guard;
    frames = refine(frames.to(device()).unsqueeze(0), {}, options).refined.squeeze(0).to(sparse.device());
  }
  engine::MotionSmoother smoother(config_.smoothing.joint_weights);
  if (!options.smooth || !smoother.active()) return frames;
  // Frame after frame on a float CPU copy; the result has the frames' dtype and device.
  torch::Tensor values = frames.to(torch::kCPU, torch::kFloat).contiguous().clone();
  smoother.smooth_sequence(values.data_ptr<float>(), values.size(0));
  return values.to(frames.options());
}

}  // namespace sage::model
