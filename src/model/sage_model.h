#pragma once
// The assembled SAGE model and its online pipeline (SAGE.md section 7). Submodules are named
// as the released checkpoints, so the full state dict keys are "<checkpoint>.<key>":
//   vqvae_upper, vqvae_lower, diffusion_upper, diffusion_lower, decoder, refiner.
#include <torch/torch.h>

#include <optional>

#include "engine/config.h"
#include "model/full_body_decoder.h"
#include "model/latent_diffusion.h"
#include "model/refiner.h"
#include "model/vqvae.h"
#include "engine/model.h"

namespace sage::model {

struct InferenceOptions {
  std::optional<double> init_noise_sigma;  // unset: the configuration's; 0: deterministic
  // Draws the initial latents (and DDIM step noise when eta > 0). A CPU generator gives the
  // same numbers on every device; unset uses the global generator.
  c10::optional<at::Generator> generator;
  int64_t batch_size = 1024;  // windows per batch for whole sequences
  // The refiner: on, off (the decoder's frames as they are), or unset: the model's default
  // (model.refiner.on_by_default).
  std::optional<bool> refine;
  // The output smoothing (model.smoothing, engine/smoothing.h) after the refiner: on (where the
  // model has one; the default) or off.
  bool smooth = true;
  // Inference (eval mode, no grad) of a CPU model runs on the engine (engine/model.h) with
  // this backend: "auto" (the fastest this CPU runs) or a backend's name
  // (engine::backend_choices()); or "libtorch": the modules' own forward, the reference. CUDA
  // models run the modules' forward.
  std::string backend = "auto";
  int threads = 0;  // the engine's threads; 0: LibTorch's intra-op thread count

  // Whether the refiner runs for a model of `config`.
  bool refines(const engine::ModelConfig& config) const {
    return refine.value_or(config.refiner.on_by_default);
  }
  // `threads`, or LibTorch's intra-op thread count.
  int engine_threads() const;
};

// A seeded CPU generator for InferenceOptions::generator.
at::Generator make_generator(uint64_t seed);

// Starting latents sigma * N(0, I) of `shape` (batch, N/2, D) float32 with `options`' device,
// drawn from `generator` (unset: the global one); zeros when sigma is 0.
torch::Tensor initial_latents(at::IntArrayRef shape, double sigma, c10::optional<at::Generator> generator,
                              const torch::TensorOptions& options = {});
// The DDIM step noise of one batch of windows on the engine, where the configuration's eta > 0
// asks for it: seeded by one draw from `generator`, after the batch's starting latents, so that
// runs repeat.
std::optional<engine::NormalSource> engine_step_noise(const engine::ModelConfig& config,
                                                      c10::optional<at::Generator> generator);

struct WindowPrediction {
  torch::Tensor upper_latent;  // (B, N/2, D)
  torch::Tensor lower_latent;  // (B, N/2, D)
  torch::Tensor motion;        // (B, N, 132) decoder output, before the refiner
};

class SageModelImpl : public torch::nn::Module {
 public:
  explicit SageModelImpl(const engine::ModelConfig& config);
  const engine::ModelConfig& config() const { return config_; }
  torch::Device device() const;

  // x_T = sigma * N(0, I), (batch, N/2, D) on the model's device; zeros when sigma is 0.
  torch::Tensor initial_latent(int64_t batch, double sigma,
                               c10::optional<at::Generator> generator = c10::nullopt) const;

  // Windows (B, N, S*18) feature-major or (B, N, S, 18) joint-major -> upper latents (DDIM),
  // lower latents (DDIM conditioned on them), decoder. No grad guard: training uses it too.
  // `step_noise` draws the DDIM step noise when eta > 0.
  WindowPrediction predict_windows(const torch::Tensor& windows, const torch::Tensor& upper_start,
                                   const torch::Tensor& lower_start,
                                   c10::optional<at::Generator> step_noise = c10::nullopt);
  // The same, drawing the starting latents (upper first, then lower) by `options`.
  WindowPrediction predict_windows(const torch::Tensor& windows, const InferenceOptions& options);

  // A whole sequence (T, S*18) feature-major or (T, S, 18) -> (T, 132) refined, by the online
  // protocol: frame t sees the last N frames (left-padded with copies of frame 0), windows are
  // batched, the last decoder frame of each goes through the refiner over the sequence, then
  // the output smoothing.
  // Inference mode; the model must be in eval mode. The result is on the input's device.
  torch::Tensor infer_sequence(const torch::Tensor& sparse, const InferenceOptions& options = {});
  // Per-frame decoder outputs (T, 132) before the refiner and the smoothing (the refiner's
  // training input).
  torch::Tensor infer_unrefined(const torch::Tensor& sparse, const InferenceOptions& options = {});

  // The engine's copy of the current weights on `backend` (rebuilt when they changed).
  const engine::Model& engine_model(engine::Backend backend);
  // Whether inference with `options` runs on the engine (else the modules' forward); fails on
  // an unknown or unavailable backend.
  bool runs_on_engine(const InferenceOptions& options) const;
  // The refiner over x (B, T, 132) from `hidden` (undefined: zeros), on the engine when
  // `options` choose it and inference allows it, as predict_windows.
  RefinerOutput refine(const torch::Tensor& x, const torch::Tensor& hidden, const InferenceOptions& options);
  // Whether inference with `options` runs the refiner (InferenceOptions::refine).
  bool refines(const InferenceOptions& options) const { return options.refines(config_); }

  Vqvae vqvae_upper{nullptr}, vqvae_lower{nullptr};
  LatentDiffusion diffusion_upper{nullptr}, diffusion_lower{nullptr};
  FullBodyDecoder decoder{nullptr};
  Refiner refiner{nullptr};

 private:
  torch::Tensor joint_major(const torch::Tensor& sparse, int64_t frame_dims) const;
  torch::Tensor window_batch(const torch::Tensor& windows) const;  // checked, joint-major
  engine::ModelConfig config_;
  // The engine's snapshot, the backend it was built for and the parameters' storage and
  // versions then.
  std::shared_ptr<const engine::Model> engine_;
  std::vector<std::pair<const void*, int64_t>> engine_stamp_;
};
TORCH_MODULE(SageModel);

// The N-frame windows of a sequence (T, S, 18) -> (T, N, S, 18), window t ending at frame t,
// the first ones left-padded with copies of frame 0.
torch::Tensor sliding_windows(const torch::Tensor& sequence, int64_t window);

}  // namespace sage::model
