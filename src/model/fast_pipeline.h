#pragma once
// The fast inference path of SageModel (selected by InferenceOptions::fast): the same
// computation as predict_windows in eval mode, rearranged for inference.
//  - Everything that depends only on the timestep is computed once per snapshot: the timestep
//    embeddings and the adaLN modulations of every block for every DDIM step (the adaLN
//    weights, a third of the diffusion weights, leave the per-frame path). The modulations are
//    the same for all windows of a batch, so LayerNorm + modulate is one layer_norm call with
//    (1 + scale, shift) as its affine parameters.
//  - Everything that depends only on the frame is computed once per frame, not once per step:
//    the condition branch of down_dim (sparse_up_conv + the condition columns of down_dim) and,
//    for the lower model, the upper-latent columns of down_dim_init.
//  - The attention scale is folded into the query rows of qkv.
//  - Optionally (`bf16`) the DiT matrix products run in bfloat16 (weights stored in bf16,
//    activations cast at each product); the residual stream, LayerNorm, softmax and the DDIM
//    update stay float32.
//  - On CPUs with AVX-512 the blocks run as one fused kernel per denoiser pass, and the other
//    linear layers of the denoisers and the decoder on a float32 kernel, all on weights packed
//    once (model/cpu_kernels.h), instead of LibTorch operators; so does the refiner's GRU.
// The snapshot copies the weights: FastPipeline::matches tells whether the model's parameters
// changed since (SageModelImpl rebuilds it then).
#include <torch/torch.h>

#include <vector>

#include "model/cpu_kernels.h"
#include "model/sage_model.h"

namespace sage::model {

// True when bf16 matrix products are fast on `device` (CUDA, or a CPU with AVX512-BF16).
bool bf16_matmul_supported(const torch::Device& device);

// Wall seconds spent per stage, accumulated by predict_windows when given (benchmarks).
struct StageSeconds {
  double upper = 0, lower = 0, decoder = 0;
};

class FastPipeline {
 public:
  FastPipeline(SageModelImpl& model, bool bf16);

  // Whether this snapshot still describes `model` (same parameter storage and versions).
  bool matches(const SageModelImpl& model, bool bf16) const;
  bool bf16() const { return bf16_; }

  // As SageModelImpl::predict_windows in eval mode: sparse (B, N, S, 18) joint-major on the
  // model's device, starts (B, N/2, D). Call under InferenceMode or NoGradGuard.
  WindowPrediction predict_windows(const torch::Tensor& sparse, const torch::Tensor& upper_start,
                                   const torch::Tensor& lower_start,
                                   c10::optional<at::Generator> step_noise = c10::nullopt,
                                   StageSeconds* seconds = nullptr);

  // One part's reverse process alone, as LatentDiffusionImpl::sample in eval mode: sparse
  // (B, N, S, 18), start (B, N/2, D), for the lower part the upper latents (B, N/2, D). Training
  // samples the frozen models' latents with these. Call under InferenceMode or NoGradGuard.
  torch::Tensor sample_upper(const torch::Tensor& sparse, const torch::Tensor& start) {
    return sample(*model_->diffusion_upper, upper_, sparse, start, {}, c10::nullopt);
  }
  torch::Tensor sample_lower(const torch::Tensor& sparse, const torch::Tensor& start,
                             const torch::Tensor& upper) {
    return sample(*model_->diffusion_lower, lower_, sparse, start, upper, c10::nullopt);
  }

  // One model's denoiser, rearranged (public for the module-by-module tests).
  struct Denoiser {
    struct Block {
      torch::Tensor qkv_w, qkv_b, proj_w, proj_b, fc1_w, fc1_b, fc2_w, fc2_b;
      // Per DDIM step: 1 + scale and shift of both LayerNorms, both gates, each (W).
      std::vector<torch::Tensor> scale1, shift1, gate1, scale2, shift2, gate2;
    };
    // Frame-constant part of the token input: (B, N/2, W) = down_dim's condition columns
    // applied to sparse_up_conv(condition) plus down_dim's bias; for the lower model also
    // the upper latents through down_dim_init's upper columns plus its bias (B, N/2, D).
    struct FrameTerms {
      torch::Tensor condition, upper;
    };
    FrameTerms frame_terms(const torch::Tensor& condition, const torch::Tensor& upper) const;
    // The denoiser's prediction of the clean latent at DDIM step `step` (index into the
    // scheduler's timesteps), equal to LatentDiffusion::denoiser_upper(noisy, t, ...).
    torch::Tensor forward(const torch::Tensor& noisy, size_t step, const FrameTerms& terms) const;

    bool lower = false;
    int64_t heads = 0, width = 0;
    torch::ScalarType dtype = torch::kFloat;  // of the matrix products
    torch::Tensor sparse_up_w, sparse_up_b;   // token mixing (N/2, N), (N/2)
    torch::Tensor down_cond_w, down_latent_w, down_b;
    torch::Tensor align_w, align_b;               // upper: align_net (N/2, N/2), (N/2)
    torch::Tensor init_upper_w, init_noisy_w, init_b, upper_align_w, upper_align_b;  // lower
    std::vector<Block> blocks;  // empty when `packed` has them
    torch::Tensor last_w, last_b;
    // The CPU kernels' copy of the weights (model/cpu_kernels.h), when they run this denoiser
    // (a CPU with AVX-512): the linear layers outside the blocks in float32, and the blocks in
    // bf16 (`blocks`, on AVX512-BF16 CPUs) or float32 (`blocks_f32`).
    struct Packed {
      cpu_kernels::PackedLinearF32 down_cond, down_latent, init_upper, init_noisy, last;
      std::vector<cpu_kernels::Block> blocks;
      std::vector<cpu_kernels::BlockF32> blocks_f32;
    };
    std::shared_ptr<const Packed> packed;
  };

  // The full-body decoder with its linear layers on the float32 kernel (CPUs with AVX-512;
  // otherwise `active` is false and the module's own forward runs). Equal to
  // FullBodyDecoderImpl::forward in eval mode.
  struct Decoder {
    struct Block {
      torch::Tensor ln1_w, ln1_b, ln2_w, ln2_b;
      cpu_kernels::PackedLinearF32 qkv, proj, fc1, fc2;  // qkv: query (pre-scaled), key, value
    };
    bool active = false;
    int64_t heads = 0, width = 0;
    torch::Tensor cond_w, cond_b, frames_w, frames_b;  // cond_encoder, sparse_up_conv as matrices
    cpu_kernels::PackedLinearF32 cond2, post_quant, head, root1, root2, body1, body2;
    std::vector<Block> blocks;
    torch::Tensor pe, ln_f_w, ln_f_b;
    torch::Tensor forward(const torch::Tensor& upper, const torch::Tensor& lower,
                          const torch::Tensor& sparse, FullBodyDecoderImpl& module) const;
  };
  const Decoder& decoder() const { return decoder_; }

  // The refiner with its GRU and output layer on the float32 kernel (CPUs with AVX-512;
  // otherwise the module's forward runs), layer by layer: each layer's input projection for all
  // frames at once, then the recurrence frame by frame. Equal to RefinerImpl::forward.
  struct Refiner {
    struct Layer {
      cpu_kernels::PackedLinearF32 input, hidden;  // weight_ih, weight_hh with their biases
    };
    bool active = false;
    std::vector<Layer> layers;
    cpu_kernels::PackedLinearF32 linear;
    RefinerOutput forward(const torch::Tensor& x, const torch::Tensor& hidden,
                          RefinerImpl& module) const;
  };
  // x (B, T, 132), `hidden` (layers, B, H) or undefined for zeros. Call under InferenceMode.
  RefinerOutput refine(const torch::Tensor& x, const torch::Tensor& hidden = {}) const {
    return refiner_.forward(x, hidden, *model_->refiner);
  }
  const Refiner& refiner() const { return refiner_; }

  const Denoiser& upper() const { return upper_; }
  const Denoiser& lower() const { return lower_; }

 private:
  torch::Tensor sample(LatentDiffusionImpl& diffusion, const Denoiser& denoiser,
                       const torch::Tensor& sparse, const torch::Tensor& start,
                       const torch::Tensor& upper, c10::optional<at::Generator> step_noise);

  SageModelImpl* model_;
  bool bf16_;
  std::vector<std::pair<const void*, int64_t>> stamp_;  // parameter storage and versions
  Denoiser upper_, lower_;
  Decoder decoder_;
  Refiner refiner_;
};

}  // namespace sage::model
