#include "model/transformer_stack.h"

#include <cmath>

namespace sage::model {

namespace nn = torch::nn;

SelfAttentionImpl::SelfAttentionImpl(int64_t width, int64_t heads, double dropout) : heads_(heads) {
  key = register_module("key", nn::Linear(width, width));
  query = register_module("query", nn::Linear(width, width));
  value = register_module("value", nn::Linear(width, width));
  proj = register_module("proj", nn::Linear(width, width));
  attn_drop_ = register_module("attn_drop", BatchDropout(dropout));
  resid_drop_ = register_module("resid_drop", BatchDropout(dropout));
}

torch::Tensor SelfAttentionImpl::forward(const torch::Tensor& x) {
  const int64_t B = x.size(0), T = x.size(1), C = x.size(2), hd = C / heads_;
  auto split = [&](const torch::Tensor& t) { return t.view({B, T, heads_, hd}).transpose(1, 2); };
  torch::Tensor k = split(key(x)), q = split(query(x)), v = split(value(x));
  torch::Tensor att = torch::matmul(q, k.transpose(-2, -1)) * (1.0 / std::sqrt(double(hd)));
  att = attn_drop_(torch::softmax(att, -1));
  torch::Tensor y = torch::matmul(att, v).transpose(1, 2).contiguous().view({B, T, C});
  return resid_drop_(proj(y));
}

TransformerBlockImpl::TransformerBlockImpl(int64_t width, int64_t heads, int64_t mlp_ratio, double dropout) {
  ln1 = register_module("ln1", nn::LayerNorm(nn::LayerNormOptions({width})));
  ln2 = register_module("ln2", nn::LayerNorm(nn::LayerNormOptions({width})));
  attn = register_module("attn", SelfAttention(width, heads, dropout));
  mlp = register_module("mlp", nn::Sequential(nn::Linear(width, mlp_ratio * width), nn::GELU(),
                                              nn::Linear(mlp_ratio * width, width), BatchDropout(dropout)));
}

torch::Tensor TransformerBlockImpl::forward(const torch::Tensor& x) {
  torch::Tensor h = x + attn(ln1(x));
  return h + mlp->forward(ln2(h));
}

torch::Tensor sine_position_table(int64_t max_length, int64_t width) {
  // Computed as the released code does (float32, odd widths padded then cut) for identical values.
  const int64_t padded = width + width % 2;
  torch::Tensor pe = torch::zeros({max_length, padded});
  torch::Tensor position = torch::arange(0, max_length, torch::kFloat).unsqueeze(1);
  torch::Tensor div =
      torch::exp(torch::arange(0, padded, 2, torch::kFloat) * (-std::log(10000.0) / double(padded)));
  using torch::indexing::Slice;
  pe.index_put_({Slice(), Slice(0, torch::indexing::None, 2)}, torch::sin(position * div));
  pe.index_put_({Slice(), Slice(1, torch::indexing::None, 2)}, torch::cos(position * div));
  return pe.index({Slice(), Slice(0, width)}).unsqueeze(0).contiguous();
}

PositionalEncodingImpl::PositionalEncodingImpl(int64_t max_length, int64_t width) {
  pe = register_buffer("pe", sine_position_table(max_length, width));
}

torch::Tensor PositionalEncodingImpl::forward(const torch::Tensor& x) {
  return x + pe.narrow(1, 0, x.size(1));
}

DownConvImpl::DownConvImpl(int64_t width) {
  conv = register_module("conv", nn::Conv1d(nn::Conv1dOptions(width, width, 3).padding(1)));
}

torch::Tensor DownConvImpl::forward(const torch::Tensor& x) {
  torch::Tensor y = torch::max_pool1d(conv(x.permute({0, 2, 1})), 2);
  return y.permute({0, 2, 1});
}

UpConvImpl::UpConvImpl(int64_t width) {
  conv = register_module("conv", nn::ConvTranspose1d(nn::ConvTranspose1dOptions(width, width, 3).stride(2)));
}

torch::Tensor UpConvImpl::forward(const torch::Tensor& x) {
  // The transposed convolution as one product and an interleave (LibTorch's CPU kernel for it,
  // forward and backward, is a slow generic path: a quarter of a VQ-VAE training step). With
  // Y_k = x W_k (W_k = weight[:, :, k]), output step p = 2t + k of the convolution collects
  // Y_k[t]; dropping p = 0 leaves out[2t] = Y_1[t] and out[2t + 1] = Y_2[t] + Y_0[t + 1].
  const int64_t B = x.size(0), T = x.size(1), C = conv->weight.size(1);
  const torch::Tensor w = conv->weight.permute({0, 2, 1}).reshape({conv->weight.size(0), 3 * C});
  const torch::Tensor y = torch::matmul(x, w).view({B, T, 3, C});
  const torch::Tensor next_y0 = torch::constant_pad_nd(y.select(2, 0).narrow(1, 1, T - 1), {0, 0, 0, 1});
  const torch::Tensor even = y.select(2, 1) + conv->bias;
  const torch::Tensor odd = y.select(2, 2) + next_y0 + conv->bias;
  return torch::stack({even, odd}, 2).view({B, 2 * T, C});
}

TransformerStackImpl::TransformerStackImpl(const StackOptions& o) {
  drop_ = register_module("drop", BatchDropout(o.input_dropout));
  blocks = register_module("blocks", nn::ModuleList());
  for (int64_t i = 0; i < o.layers; ++i)
    blocks->push_back(TransformerBlock(o.width, o.heads, o.mlp_ratio, o.block_dropout));
  pos = register_module("pos", nn::ModuleList(PositionalEncoding(o.max_length, o.width)));
  ln_f = register_module("ln_f", nn::LayerNorm(nn::LayerNormOptions({o.width})));
  head = register_module("head", nn::Linear(nn::LinearOptions(o.width, o.width).bias(false)));
  init_stack_weights(*this);
  if (o.down_sample) {
    down_conv = register_module("down_conv", DownConv(o.width));
  } else {
    up_conv = register_module("up_conv", UpConv(o.width));
  }
}

torch::Tensor TransformerStackImpl::forward(const torch::Tensor& input) {
  torch::Tensor x = down_conv ? down_conv(input) : input;
  x = drop_(x);
  x = pos[0]->as<PositionalEncoding>()->forward(x);
  for (const auto& block : *blocks) x = block->as<TransformerBlock>()->forward(x);
  if (up_conv) x = up_conv(x);
  return head(ln_f(x));
}

void init_stack_weights(TransformerStackImpl& stack) {
  torch::NoGradGuard no_grad;
  for (auto& module : stack.modules(/*include_self=*/false)) {
    if (auto* linear = module->as<nn::Linear>()) {
      linear->weight.normal_(0.0, 0.02);
      if (linear->bias.defined()) linear->bias.zero_();
    } else if (auto* norm = module->as<nn::LayerNorm>()) {
      norm->weight.fill_(1.0);
      norm->bias.zero_();
    }
  }
}

}  // namespace sage::model
