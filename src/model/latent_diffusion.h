#pragma once
// The two latent diffusion models (SAGE.md section 4). Names as in the released checkpoints:
//   cond_encoder, cond_encoder2, denoiser_upper.{embed_timestep.mlp.0/2, sparse_up_conv,
//   align_net | down_dim_init + upper_align_net, down_dim, blocks.N, last}
// (the lower model's denoiser is also called `denoiser_upper` there).
#include <torch/torch.h>

#include "engine/config.h"
#include "model/ddim_scheduler.h"

namespace sage::model {

// Sinusoidal frequencies [cos(t f), sin(t f)], f_i = exp(-ln(10000) i / (dim/2)), then an MLP.
// N(0, I) samples of `sizes` with `options`; with a generator they are drawn on its device
// (a seeded CPU generator gives the same numbers whatever the target device).
torch::Tensor draw_normal(at::IntArrayRef sizes, c10::optional<at::Generator> generator,
                          const torch::TensorOptions& options);

class TimestepEmbedderImpl : public torch::nn::Module {
 public:
  TimestepEmbedderImpl(int64_t width, int64_t frequencies);
  torch::Tensor forward(const torch::Tensor& timesteps);  // (B,) -> (B, width)
  static torch::Tensor frequency_embedding(const torch::Tensor& timesteps, int64_t dim);
  // The released initialisation of its two Linear weights, N(0, 0.02) (the denoiser calls it
  // once its other layers exist, keeping the order of the random draws).
  void init_weights();

 private:
  torch::nn::Sequential mlp{nullptr};
  int64_t frequencies_;
};
TORCH_MODULE(TimestepEmbedder);

// Fused-qkv attention of the DiT blocks (attn.qkv, attn.proj).
class DitAttentionImpl : public torch::nn::Module {
 public:
  DitAttentionImpl(int64_t width, int64_t heads);
  torch::Tensor forward(const torch::Tensor& x);

 private:
  torch::nn::Linear qkv{nullptr}, proj{nullptr};
  int64_t heads_;
};
TORCH_MODULE(DitAttention);

class DitMlpImpl : public torch::nn::Module {
 public:
  DitMlpImpl(int64_t width, int64_t hidden);
  torch::Tensor forward(const torch::Tensor& x);  // fc2(gelu_tanh(fc1(x)))

 private:
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(DitMlp);

// adaLN-conditioned block: (shift1, scale1, gate1, shift2, scale2, gate2) = Linear(SiLU(c)).
class DitBlockImpl : public torch::nn::Module {
 public:
  DitBlockImpl(int64_t width, int64_t heads, int64_t mlp_ratio);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& c);  // (B,T,W), (B,W)

 private:
  DitAttention attn{nullptr};
  DitMlp mlp{nullptr};
  torch::nn::Sequential adaLN_modulation{nullptr};
  int64_t width_;
};
TORCH_MODULE(DitBlock);

class DenoiserImpl : public torch::nn::Module {
 public:
  // `lower`: the lower model, conditioned on upper latents (down_dim_init + upper_align_net).
  DenoiserImpl(const engine::DiffusionConfig& config, int64_t layers, int64_t window, int64_t latent_dim,
               bool lower);
  // noisy (B, N/2, D), timesteps (B,) int64, condition (B, N, W), upper (B, N/2, D) for the
  // lower model. Returns the predicted clean latent (B, N/2, D).
  torch::Tensor forward(const torch::Tensor& noisy, const torch::Tensor& timesteps,
                        const torch::Tensor& condition, const torch::Tensor& upper = {});

  bool is_lower() const { return lower_; }

 private:
  TimestepEmbedder embed_timestep{nullptr};
  torch::nn::Conv1d sparse_up_conv{nullptr};
  torch::nn::Conv1d align_net{nullptr};        // upper model
  torch::nn::Linear down_dim_init{nullptr};    // lower model
  torch::nn::Conv1d upper_align_net{nullptr};  // lower model
  torch::nn::Linear down_dim{nullptr};
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::Linear last{nullptr};
  bool lower_;
};
TORCH_MODULE(Denoiser);

class LatentDiffusionImpl : public torch::nn::Module {
 public:
  LatentDiffusionImpl(const engine::ModelConfig& config, bool lower);

  // Condition (B, N, W) from sparse (B, N, S, 18). In training, per sample, condition_mask_rows
  // random rows (drawn with replacement, as released) of the cond_encoder output are set to
  // condition_mask_value.
  torch::Tensor condition(const torch::Tensor& sparse);
  // Training forward: random t uniform in [0, train_steps), x_t = add_noise(clean, eps, t),
  // returns the predicted clean latent. `generator` (optional) draws eps and t.
  torch::Tensor forward(const torch::Tensor& clean, const torch::Tensor& sparse,
                        const torch::Tensor& upper = {},
                        c10::optional<at::Generator> generator = c10::nullopt);
  // The reverse process from x = start (B, N/2, D) (init_noise_sigma * N(0, I)); `step_noise`
  // supplies the per-step noise when eta > 0. Gradients flow (no guard inside).
  torch::Tensor sample(const torch::Tensor& sparse, const torch::Tensor& start,
                       const torch::Tensor& upper = {},
                       c10::optional<at::Generator> step_noise = c10::nullopt);

  // One denoiser evaluation: the clean latent (B, N/2, D) predicted from `noisy` at `timesteps`
  // (B,) int64 given `condition` (B, N, W) and, for the lower model, the upper latent.
  torch::Tensor denoise(const torch::Tensor& noisy, const torch::Tensor& timesteps,
                        const torch::Tensor& condition, const torch::Tensor& upper = {});

  const DdimScheduler& scheduler() const { return scheduler_; }
  int64_t latent_dim() const { return latent_dim_; }

 private:
  torch::nn::Conv1d cond_encoder{nullptr};
  torch::nn::Linear cond_encoder2{nullptr};
  Denoiser denoiser_upper{nullptr};
  engine::DiffusionConfig config_;
  DdimScheduler scheduler_;
  int64_t latent_dim_, sparse_joints_;
};
TORCH_MODULE(LatentDiffusion);

}  // namespace sage::model
