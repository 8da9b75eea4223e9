#pragma once
// The transformer block stacks shared by both VQ-VAEs and the full-body decoder (SAGE.md
// section 3, items 2 and 5). Module names follow the released checkpoints:
//   blocks.N.{ln1, ln2, attn.{key, query, value, proj}, mlp.0, mlp.2}, pos.0.pe, ln_f, head,
//   down_conv.conv (encoder) or up_conv.conv (decoder).
#include <torch/torch.h>

#include "model/batch_shard.h"

namespace sage::model {

struct StackOptions {
  int64_t width = 256;
  int64_t heads = 4;
  int64_t layers = 4;
  int64_t mlp_ratio = 4;
  double input_dropout = 0.0;  // on the stack input (after down-sampling for the encoder)
  double block_dropout = 0.1;  // attention weights, attention output, MLP output
  int64_t max_length = 2048;   // rows of the sine table
  bool down_sample = true;     // true: encoder (conv + max-pool /2); false: decoder (x2)
};

// Multi-head self-attention with separate key/query/value projections.
class SelfAttentionImpl : public torch::nn::Module {
 public:
  SelfAttentionImpl(int64_t width, int64_t heads, double dropout);
  torch::Tensor forward(const torch::Tensor& x);  // (B, T, C)

 private:
  torch::nn::Linear key{nullptr}, query{nullptr}, value{nullptr}, proj{nullptr};
  int64_t heads_;
  BatchDropout attn_drop_{nullptr}, resid_drop_{nullptr};
};
TORCH_MODULE(SelfAttention);

// Pre-norm block: x += attn(ln1(x)); x += mlp(ln2(x)), MLP = Linear, exact GELU, Linear, Dropout.
class TransformerBlockImpl : public torch::nn::Module {
 public:
  TransformerBlockImpl(int64_t width, int64_t heads, int64_t mlp_ratio, double dropout);
  torch::Tensor forward(const torch::Tensor& x);

 private:
  torch::nn::LayerNorm ln1{nullptr}, ln2{nullptr};
  SelfAttention attn{nullptr};
  torch::nn::Sequential mlp{nullptr};
};
TORCH_MODULE(TransformerBlock);

// Frozen sine table: pe[pos, 2i] = sin(pos 10000^(-2i/d)), pe[pos, 2i+1] = cos(...), (1, L, d).
torch::Tensor sine_position_table(int64_t max_length, int64_t width);

class PositionalEncodingImpl : public torch::nn::Module {
 public:
  PositionalEncodingImpl(int64_t max_length, int64_t width);
  torch::Tensor forward(const torch::Tensor& x);  // x + pe[:, :T]

 private:
  torch::Tensor pe;
};
TORCH_MODULE(PositionalEncoding);

// Conv1d(k=3, pad=1) over time then MaxPool1d(2): (B, T, C) -> (B, T/2, C).
class DownConvImpl : public torch::nn::Module {
 public:
  explicit DownConvImpl(int64_t width);
  torch::Tensor forward(const torch::Tensor& x);

 private:
  torch::nn::Conv1d conv{nullptr};
};
TORCH_MODULE(DownConv);

// ConvTranspose1d(k=3, stride=2) over time, first output step dropped: (B, T, C) -> (B, 2T, C).
class UpConvImpl : public torch::nn::Module {
 public:
  explicit UpConvImpl(int64_t width);
  torch::Tensor forward(const torch::Tensor& x);

 private:
  torch::nn::ConvTranspose1d conv{nullptr};
};
TORCH_MODULE(UpConv);

// Encoder: down_conv, dropout, +pe, blocks, ln_f, head.
// Decoder: dropout, +pe, blocks, up_conv, ln_f, head.
class TransformerStackImpl : public torch::nn::Module {
 public:
  explicit TransformerStackImpl(const StackOptions& options);
  torch::Tensor forward(const torch::Tensor& x);  // (B, T, C)

 private:
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::ModuleList pos{nullptr};
  torch::nn::LayerNorm ln_f{nullptr};
  torch::nn::Linear head{nullptr};
  DownConv down_conv{nullptr};
  UpConv up_conv{nullptr};
  BatchDropout drop_{nullptr};
};
TORCH_MODULE(TransformerStack);

// The released stacks' initialisation: Linear weights N(0, 0.02) and zero biases, LayerNorm 1/0,
// applied to the blocks and the head (not to the resampling convolutions).
void init_stack_weights(TransformerStackImpl& stack);

}  // namespace sage::model
