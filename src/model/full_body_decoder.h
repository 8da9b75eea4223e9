#pragma once
// The full-body decoder (SAGE.md section 5): cond_encoder, cond_encoder2, sparse_up_conv,
// post_quant_emb, decoder_stacks.0, reg_body, reg_root, as in the released checkpoint.
#include <torch/torch.h>

#include "engine/config.h"
#include "model/transformer_stack.h"

namespace sage::model {

class FullBodyDecoderImpl : public torch::nn::Module {
 public:
  explicit FullBodyDecoderImpl(const engine::ModelConfig& config);
  // upper, lower (B, N/2, D), sparse (B, N, S, 18) -> (B, N, 132) = [root 6D, 21 joints 6D].
  torch::Tensor forward(const torch::Tensor& upper, const torch::Tensor& lower, const torch::Tensor& sparse);

 private:
  torch::nn::Conv1d cond_encoder{nullptr};
  torch::nn::Linear cond_encoder2{nullptr};
  torch::nn::Conv1d sparse_up_conv{nullptr};
  torch::nn::Linear post_quant_emb{nullptr};
  torch::nn::ModuleList decoder_stacks{nullptr};
  torch::nn::Sequential reg_body{nullptr}, reg_root{nullptr};
  int64_t sparse_joints_, condition_rows_;
  TransformerStack decoder_{nullptr};
};
TORCH_MODULE(FullBodyDecoder);

}  // namespace sage::model
