#include "model/full_body_decoder.h"

namespace sage::model {

namespace nn = torch::nn;

FullBodyDecoderImpl::FullBodyDecoderImpl(const engine::ModelConfig& config)
    : sparse_joints_(int64_t(config.sparse_joints.size())), condition_rows_(config.decoder.condition_rows) {
  const auto& c = config.decoder;
  const int64_t w = c.width;
  cond_encoder =
      register_module("cond_encoder", nn::Conv1d(nn::Conv1dOptions(sparse_joints_, condition_rows_, 1)));
  cond_encoder2 = register_module("cond_encoder2", nn::Linear(condition_rows_ * 18, c.condition_dim));
  sparse_up_conv =
      register_module("sparse_up_conv", nn::Conv1d(nn::Conv1dOptions(config.window, config.window / 2, 1)));
  post_quant_emb =
      register_module("post_quant_emb", nn::Linear(c.condition_dim + 2 * config.vqvae.latent_dim, w));
  StackOptions stack;
  stack.width = w;
  stack.heads = c.heads;
  stack.layers = c.layers;
  stack.mlp_ratio = c.mlp_ratio;
  stack.input_dropout = c.input_dropout;
  stack.block_dropout = c.block_dropout;
  stack.max_length = c.max_length;
  stack.down_sample = false;
  decoder_ = TransformerStack(stack);
  decoder_stacks = register_module("decoder_stacks", nn::ModuleList(decoder_));
  reg_body = register_module(
      "reg_body", nn::Sequential(nn::Linear(w, w), nn::ReLU(), nn::Linear(w, config.motion_dim() - 6)));
  reg_root = register_module("reg_root", nn::Sequential(nn::Linear(w, w), nn::ReLU(), nn::Linear(w, 6)));
}

torch::Tensor FullBodyDecoderImpl::forward(const torch::Tensor& upper, const torch::Tensor& lower,
                                           const torch::Tensor& sparse) {
  const int64_t B = sparse.size(0), N = sparse.size(1);
  torch::Tensor cond = cond_encoder(sparse.reshape({B * N, sparse_joints_, 18}));
  cond = sparse_up_conv(cond_encoder2(cond.reshape({B, N, condition_rows_ * 18})));
  torch::Tensor y = decoder_(post_quant_emb(torch::cat({cond, upper, lower}, -1)));
  return torch::cat({reg_root->forward(y), reg_body->forward(y)}, -1);
}

}  // namespace sage::model
