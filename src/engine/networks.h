#pragma once
// The SAGE networks for inference (SAGE.md sections 4-6), built once from a model's weights by
// their state-dict names (engine/weights.h), on one backend. Buffers are row-major float32;
// shapes are in each declaration (B windows, N frames per window, S observed joints, D latent
// width). Every network is equal to its LibTorch module in eval mode (tests/engine/).
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "engine/backend.h"
#include "engine/config.h"
#include "engine/ddim.h"
#include "engine/ops.h"
#include "engine/random.h"
#include "engine/weights.h"

namespace sage::engine {

// A stack of adaLN DiT blocks whose modulation depends only on the DDIM step: every block's
// (shift1, 1 + scale1, gate1, shift2, 1 + scale2, gate2) is computed once per step from the
// timestep embedding, and the attention scale is folded into the queries. It runs as its
// backend's fused stack (BackendTable::dit_stack) where the backend has one for its shape, else
// op by op on the backend's linear layers.
class DitStack {
 public:
  DitStack() = default;
  // `prefix` ends with "denoiser_upper.": its embed_timestep and blocks.<i> are read.
  DitStack(const Weights& w, const std::string& prefix, const DiffusionConfig& config, int64_t layers,
           const Ddim& ddim, Backend backend);
  // The blocks (weights read here, not kept) of `shape`, every block with the same steps.
  DitStack(const DitShape& shape, std::vector<DitBlockWeights> blocks, Backend backend);
  // x (batch * tokens, width), updated in place by every block at DDIM step index `step`.
  void run(float* x, int64_t batch, int64_t tokens, size_t step, int threads) const;

 private:
  struct Block {
    Linear qkv, proj, fc1, fc2;
    std::vector<std::vector<float>> modulation;  // per step, 6 * width
  };
  DitShape shape_;
  std::shared_ptr<const PackedWeights> fused_;  // the backend's fused stack, or null
  decltype(BackendTable::dit_stack) run_fused_ = nullptr;
  std::vector<Block> blocks_;  // without a fused stack
};

// One latent diffusion model: its condition encoder (cond_encoder, cond_encoder2) and denoiser,
// sampled by DDIM. What depends only on the window (the condition's token mixing and its
// columns of down_dim; for the lower model, the upper latents' columns of down_dim_init) is
// computed once per window, not once per step.
class Diffusion {
 public:
  Diffusion() = default;
  // `prefix`: "diffusion_upper." or "diffusion_lower." (`lower`).
  Diffusion(const Weights& w, const std::string& prefix, const ModelConfig& config, bool lower,
            Backend backend);
  // sparse (B, N, S, 18); x (B, N/2, D): the start x_T in, the sampled latent out; upper
  // (B, N/2, D) for the lower model, null for the upper. `step_noise` draws the DDIM noise
  // when eta > 0 (required then).
  void sample(const float* sparse, int64_t batch, const float* upper, float* x, NormalSource* step_noise,
              int threads) const;
  // The denoiser's clean-latent prediction z0 (B, N/2, D) from `noisy` at DDIM step index `step`.
  void denoise(const float* sparse, int64_t batch, const float* upper, const float* noisy, size_t step,
               float* z0, int threads) const;
  const Ddim& ddim() const { return ddim_; }

 private:
  // Buffers of the caller's scratch scope (`owner`).
  struct WindowTerms {
    std::vector<float>* condition;  // (B, N/2, W): down_dim's condition columns and bias
    std::vector<float>* upper;      // lower model: (B, N/2, D) down_dim_init's upper columns and bias
  };
  WindowTerms window_terms(const float* sparse, int64_t batch, const float* upper, int threads,
                           ScratchScope& owner) const;
  void predict(const WindowTerms& terms, int64_t batch, const float* noisy, size_t step, float* z0,
               int threads) const;

  bool lower_ = false;
  int64_t window_ = 0, joints_ = 0, rows_ = 0, width_ = 0, latent_ = 0;
  Ddim ddim_{DiffusionConfig{}};
  std::vector<float> cond_w_, cond_b_, up_w_, up_b_, align_w_, align_b_;
  Linear cond2_, down_cond_, down_latent_, init_upper_, init_noisy_, last_;
  DitStack stack_;
};

// The full-body decoder: latents of both parts and the window's observations to the window's
// motion, [root 6D, 21 joints 6D] per frame.
class Decoder {
 public:
  Decoder() = default;
  Decoder(const Weights& w, const std::string& prefix, const ModelConfig& config, Backend backend);
  // upper, lower (B, N/2, D), sparse (B, N, S, 18) -> motion (B, N, 132), or only each window's
  // last frame (B, 132) when `last_only` (what inference uses).
  void forward(const float* upper, const float* lower, const float* sparse, int64_t batch, bool last_only,
               float* motion, int threads) const;

 private:
  struct Block {
    std::vector<float> ln1_w, ln1_b, ln2_w, ln2_b;
    Linear qkv, proj, fc1, fc2;  // qkv: query (pre-scaled), key, value
  };
  int64_t window_ = 0, joints_ = 0, rows_ = 0, width_ = 0, heads_ = 0, latent_ = 0, motion_ = 0;
  std::vector<float> cond_w_, cond_b_, up_w_, up_b_, pe_, ln_f_w_, ln_f_b_, up_conv_b_;
  Linear cond2_, post_quant_, up_conv_, head_, root1_, root2_, body1_, body2_;
  std::vector<Block> blocks_;
};

// The refiner: a GRU over the frames (PyTorch's gate order r, z, n) and a linear residual.
class Refiner {
 public:
  Refiner() = default;
  Refiner(const Weights& w, const std::string& prefix, const ModelConfig& config, Backend backend);
  // One sequence: x (frames, 132) -> refined (frames, 132) = x + linear(gru(x)); `hidden`
  // (layers, H) is the state before the first frame, and after the last on return.
  void forward(const float* x, int64_t frames, float* hidden, float* refined, int threads) const;
  int64_t layers() const { return int64_t(layers_.size()); }
  int64_t hidden() const { return hidden_; }

 private:
  struct Layer {
    Linear input, recurrent;  // weight_ih, weight_hh with their biases
  };
  int64_t hidden_ = 0, motion_ = 0;
  std::vector<Layer> layers_;
  Linear linear_;
};

}  // namespace sage::engine
