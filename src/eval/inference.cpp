#include "eval/inference.h"

#include <algorithm>

#include "core/files.h"
#include "data/features.h"
#include "engine/smoothing.h"
#include "engine/stream.h"
#include "io/model_file.h"
#include "io/recording.h"
#include "model/model_loading.h"
#include "sage/error.h"

namespace sage::eval {

namespace {

// The LibTorch modules' draws (SageModelImpl::predict_windows) for the engine, batch by batch:
// the upper starting latents, the lower ones, then the DDIM step noise's seed.
class GeneratorNoise final : public engine::SequenceNoise {
 public:
  GeneratorNoise(const engine::ModelConfig& config, double sigma, c10::optional<at::Generator> generator)
      : config_(config), sigma_(sigma), generator_(std::move(generator)) {}

  void starts(int64_t batch, float* upper, float* lower) override {
    for (float* out : {upper, lower}) {
      const at::Tensor x = model::initial_latents({batch, config_.latent_length(), config_.vqvae.latent_dim},
                                                  sigma_, generator_)
                               .contiguous();
      std::copy(x.data_ptr<float>(), x.data_ptr<float>() + x.numel(), out);
    }
    step_noise_ = model::engine_step_noise(config_, generator_);
  }
  engine::NormalSource* step_noise() override { return step_noise_ ? &*step_noise_ : nullptr; }

 private:
  const engine::ModelConfig& config_;
  double sigma_;
  c10::optional<at::Generator> generator_;
  std::optional<engine::NormalSource> step_noise_;
};

}  // namespace

InferenceModel::InferenceModel(const std::string& path, const c10::Device& device, int64_t steps)
    : path_(path), device_(device), file_(engine::read_model_weights(path)), config_(file_.config()) {
  if (steps > 0) config_.override_inference_steps(steps, "--steps");
  skeleton_ = skeleton_from_model_meta(file_.meta_json, path_);
}

bool InferenceModel::smooths(const model::InferenceOptions& options) const {
  return options.smooth && engine::MotionSmoother(config_.smoothing.joint_weights).active();
}

at::Tensor InferenceModel::infer_sequence(const at::Tensor& sparse, const model::InferenceOptions& options) {
  const int64_t width = config_.sparse_dim();
  if (!sparse.defined() || sparse.dim() != 2 || sparse.size(1) != width)
    fail("sparse input", "expected (T, " + std::to_string(width) + ") feature-major, got " +
                             (sparse.defined() ? c10::str(sparse.sizes()) : "none"));
  if (sparse.size(0) == 0) fail("sparse input", "the sequence has no frames");
  if (options.backend != "libtorch")
    engine::resolve_backend(options.backend, "backend");  // an unknown name fails on every device
  if (options.backend == "libtorch" || !device_.is_cpu()) {
    if (!reference_) {
      io::ModelFile file = io::load_model_file(path_);
      file.config_json = engine::model_config_document(config_);
      reference_ = model::sage_model_from_file(file, device_, path_);
    }
    return reference_->infer_sequence(sparse.to(device_), options).to(at::kCPU, at::kFloat);
  }
  const engine::Backend backend = engine::resolve_backend(options.backend, "backend");
  if (!engine_ || engine_->backend() != backend) {
    engine_.reset();  // one copy of the packed weights at a time
    engine_.emplace(config_, file_.weights, backend);
  }
  const int64_t T = sparse.size(0);
  const at::Tensor joints = data::sparse_to_joint_major(sparse.to(at::kCPU, at::kFloat)).contiguous();
  at::Tensor motion = at::empty({T, config_.motion_dim()}, at::kFloat);
  engine::SequenceOptions sequence;
  sequence.batch_size = options.batch_size;
  sequence.refine = refines(options);
  sequence.smooth = options.smooth;
  sequence.threads = options.engine_threads();
  GeneratorNoise noise(config_, options.init_noise_sigma.value_or(config_.diffusion.init_noise_sigma),
                       options.generator);
  engine::infer_sequence(*engine_, joints.data_ptr<float>(), T, sequence, noise, motion.data_ptr<float>());
  return motion;
}

namespace {

void check_output(const InferenceModel& model, const MotionRequest& request, InputFiles inputs) {
  if (request.output.empty()) return;
  motion_format_for(request.output);  // an unknown extension fails before any work
  inputs.add(model.path());
  inputs.add(request.skeleton);
  inputs.add(request.body);
  require_not_an_input(request.output, inputs, request.output_option);
}

MotionPrediction predict(InferenceModel& model, SparseInput input, const std::string& where,
                         const MotionRequest& request) {
  const int64_t width = model.config().sparse_dim();
  if (input.sparse.size(1) != width)
    fail(where, "the model expects " + std::to_string(width) + " sparse features per frame, the input has " +
                    std::to_string(input.sparse.size(1)));
  MotionPrediction out;
  out.skeleton = prediction_skeleton(request.skeleton, model.skeleton(), request.body);
  std::vector<at::Tensor> segments;
  for (size_t i = 0; i < input.segment_starts.size(); ++i) {
    const auto [begin, end] = io::segment_bounds(input.segment_starts, i, input.sparse.size(0));
    // Every segment draws its noise from the generator's starting state, as if inferred alone.
    model::InferenceOptions segment = request.options;
    if (segment.generator) segment.generator = segment.generator->clone();
    segments.push_back(model.infer_sequence(input.sparse.slice(0, begin, end), segment));
  }
  out.rotation_6d = at::cat(segments);
  out.locked = request.ik && out.skeleton;
  if (out.locked) out.rotation_6d = lock_to_sparse(*out.skeleton, out.rotation_6d, input.sparse);
  out.feet_locked = request.foot_lock && out.skeleton;
  if (out.feet_locked) out.rotation_6d = lock_feet_to_floor(*out.skeleton, out.rotation_6d, input.sparse);
  if (!request.output.empty())
    out.placed =
        write_prediction(request.output, out.rotation_6d, input.head_positions, out.skeleton, input.fps);
  else if (out.skeleton)
    out.placed = place_motion(out.rotation_6d, input.head_positions, *out.skeleton);
  out.input = std::move(input);
  return out;
}

}  // namespace

MotionPrediction predict_motion(InferenceModel& model, const std::string& input_path,
                                const MotionRequest& request) {
  check_output(model, request, {input_path});
  return predict(model, read_sparse_input(input_path, request.frame, model.config().window), input_path,
                 request);
}

MotionPrediction predict_motion(InferenceModel& model, SparseInput input, const std::string& where,
                                const MotionRequest& request) {
  check_output(model, request, {});
  return predict(model, std::move(input), where, request);
}

}  // namespace sage::eval
