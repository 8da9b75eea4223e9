#include "model/fast_pipeline.h"

#include <chrono>
#include <cmath>

namespace sage::model {
namespace {

namespace nn = torch::nn;

// A detached contiguous copy, so that the snapshot never aliases a trained parameter.
torch::Tensor snapshot(const torch::Tensor& t, torch::ScalarType dtype = torch::kFloat) {
  return t.detach().to(dtype, /*non_blocking=*/false, /*copy=*/true).contiguous();
}

// A kernel-1 Conv1d over (B, C_in, L) as a (C_out, C_in) matrix: it mixes the tokens.
torch::Tensor conv_matrix(const nn::Conv1d& conv) { return snapshot(conv->weight.squeeze(-1)); }

// Token mixing of x (B, C_in, L) by a kernel-1 convolution (C_out, C_in), bias (C_out).
torch::Tensor mix_tokens(const torch::Tensor& w, const torch::Tensor& b, const torch::Tensor& x) {
  return at::matmul(w, x) + b.unsqueeze(-1);
}

// x (..., in) @ w^T + b with x cast to w's dtype, the result back in float32.
torch::Tensor linear_as(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b) {
  return at::linear(x.to(w.scalar_type()), w, b).to(torch::kFloat);
}

// A linear layer's weight (out, in) and bias (may be undefined) packed by `pack`, which takes
// CPU float32 pointers as cpu_kernels::pack_linear*.
template <typename Pack>
auto pack_with(Pack pack, const torch::Tensor& weight, const torch::Tensor& bias) {
  torch::Tensor w = weight.detach().to(torch::kCPU, torch::kFloat).contiguous();
  torch::Tensor b = bias.defined() ? bias.detach().to(torch::kCPU, torch::kFloat).contiguous() : bias;
  return pack(w.data_ptr<float>(), b.defined() ? b.data_ptr<float>() : nullptr, w.size(0),
              w.size(1));
}
cpu_kernels::PackedLinearF32 pack_f32(const torch::Tensor& weight, const torch::Tensor& bias = {}) {
  return pack_with(cpu_kernels::pack_linear_f32, weight, bias);
}
cpu_kernels::PackedLinear pack_bf16(const torch::Tensor& weight, const torch::Tensor& bias) {
  return pack_with(cpu_kernels::pack_linear, weight, bias);
}

// x (..., in) W^T + b by the float32 kernel, added to `base` (same shape as the result) if given.
torch::Tensor packed_linear(const torch::Tensor& x, const cpu_kernels::PackedLinearF32& w,
                            const torch::Tensor& base = {}) {
  torch::Tensor input = x.to(torch::kFloat).contiguous();
  std::vector<int64_t> shape = x.sizes().vec();
  shape.back() = w.out;
  TORCH_CHECK(x.size(-1) == w.in && (!base.defined() || base.sizes().vec() == shape),
              "packed_linear: input or base of the wrong shape");
  torch::Tensor y = base.defined() ? base.to(torch::kFloat).clone(at::MemoryFormat::Contiguous)
                                   : torch::empty(shape, input.options());
  cpu_kernels::linear_f32(input.data_ptr<float>(), input.numel() / w.in, w, y.data_ptr<float>(),
                          base.defined(), at::get_num_threads());
  return y;
}

std::vector<std::pair<const void*, int64_t>> parameter_stamp(const SageModelImpl& model) {
  std::vector<std::pair<const void*, int64_t>> stamp;
  for (const auto& p : model.parameters()) stamp.emplace_back(p.data_ptr(), p._version());
  return stamp;
}

FastPipeline::Denoiser rearrange(DenoiserImpl& d, const DiffusionConfig& config,
                                 const DdimScheduler& scheduler, int64_t latent_dim,
                                 torch::ScalarType dtype) {
  FastPipeline::Denoiser out;
  const int64_t W = config.width, hd = W / config.heads;
  out.lower = d.is_lower();
  out.heads = config.heads;
  out.width = W;
  out.dtype = dtype;
  out.sparse_up_w = conv_matrix(d.sparse_up_conv);
  out.sparse_up_b = snapshot(d.sparse_up_conv->bias);
  out.down_cond_w = snapshot(d.down_dim->weight.narrow(1, 0, W));
  out.down_latent_w = snapshot(d.down_dim->weight.narrow(1, W, latent_dim));
  out.down_b = snapshot(d.down_dim->bias);
  if (out.lower) {
    out.init_upper_w = snapshot(d.down_dim_init->weight.narrow(1, 0, latent_dim));
    out.init_noisy_w = snapshot(d.down_dim_init->weight.narrow(1, latent_dim, latent_dim));
    out.init_b = snapshot(d.down_dim_init->bias);
    out.upper_align_w = conv_matrix(d.upper_align_net);
    out.upper_align_b = snapshot(d.upper_align_net->bias);
  } else {
    out.align_w = conv_matrix(d.align_net);
    out.align_b = snapshot(d.align_net->bias);
  }
  out.last_w = snapshot(d.last->weight);
  out.last_b = snapshot(d.last->bias);

  std::vector<int64_t> steps = scheduler.timesteps();
  auto device = d.last->weight.device();
  torch::Tensor t_emb =
      d.embed_timestep(torch::tensor(steps, torch::TensorOptions(torch::kLong)).to(device));
  const int64_t hidden = config.mlp_ratio * W;
  const bool kernels = device.is_cpu() && cpu_kernels::float32_available();
  const bool fused =
      kernels && cpu_kernels::supports(W, config.heads, hidden, dtype == torch::kBFloat16);
  auto packed = std::make_shared<FastPipeline::Denoiser::Packed>();
  if (kernels) {
    packed->down_cond = pack_f32(out.down_cond_w, out.down_b);
    packed->down_latent = pack_f32(out.down_latent_w);
    if (out.lower) {
      packed->init_upper = pack_f32(out.init_upper_w, out.init_b);
      packed->init_noisy = pack_f32(out.init_noisy_w);
    }
    packed->last = pack_f32(out.last_w, out.last_b);
  }
  for (const auto& module : *d.blocks) {
    auto& block = *module->as<DitBlockImpl>();
    // Queries pre-scaled by hd^-1/2 (exact for power-of-two head sizes).
    torch::Tensor qkv_w = snapshot(block.attn->qkv->weight), qkv_b = snapshot(block.attn->qkv->bias);
    const double scale = std::pow(double(hd), -0.5);
    qkv_w.narrow(0, 0, W).mul_(scale);
    qkv_b.narrow(0, 0, W).mul_(scale);
    torch::Tensor mod = block.adaLN_modulation->forward(t_emb).detach().to(torch::kFloat);
    std::vector<std::vector<torch::Tensor>> per_step;  // shift1, 1 + scale1, gate1, ... (W)
    for (size_t s = 0; s < steps.size(); ++s) {
      std::vector<torch::Tensor> m = mod[int64_t(s)].chunk(6, 0);
      per_step.push_back({m[0].contiguous(), (1 + m[1]).contiguous(), m[2].contiguous(),
                          m[3].contiguous(), (1 + m[4]).contiguous(), m[5].contiguous()});
    }
    if (fused) {
      auto modulation = [&](auto& block) {
        for (const auto& m : per_step) {
          torch::Tensor all = torch::cat(m).to(torch::kCPU).contiguous();
          block.modulation.emplace_back(all.data_ptr<float>(), all.data_ptr<float>() + all.numel());
        }
      };
      const auto &proj = block.attn->proj, &fc1 = block.mlp->fc1, &fc2 = block.mlp->fc2;
      if (dtype == torch::kBFloat16) {
        cpu_kernels::Block k{pack_bf16(qkv_w, qkv_b), pack_bf16(proj->weight, proj->bias),
                             pack_bf16(fc1->weight, fc1->bias), pack_bf16(fc2->weight, fc2->bias),
                             {}};
        modulation(k);
        packed->blocks.push_back(std::move(k));
      } else {
        cpu_kernels::BlockF32 k{pack_f32(qkv_w, qkv_b), pack_f32(proj->weight, proj->bias),
                                pack_f32(fc1->weight, fc1->bias), pack_f32(fc2->weight, fc2->bias),
                                {}};
        modulation(k);
        packed->blocks_f32.push_back(std::move(k));
      }
      continue;
    }
    FastPipeline::Denoiser::Block b;
    b.qkv_w = qkv_w.to(dtype);
    b.qkv_b = qkv_b.to(dtype);
    b.proj_w = snapshot(block.attn->proj->weight, dtype);
    b.proj_b = snapshot(block.attn->proj->bias, dtype);
    b.fc1_w = snapshot(block.mlp->fc1->weight, dtype);
    b.fc1_b = snapshot(block.mlp->fc1->bias, dtype);
    b.fc2_w = snapshot(block.mlp->fc2->weight, dtype);
    b.fc2_b = snapshot(block.mlp->fc2->bias, dtype);
    for (const auto& m : per_step) {
      b.shift1.push_back(m[0]);
      b.scale1.push_back(m[1]);
      b.gate1.push_back(m[2]);
      b.shift2.push_back(m[3]);
      b.scale2.push_back(m[4]);
      b.gate2.push_back(m[5]);
    }
    out.blocks.push_back(std::move(b));
  }
  if (kernels) out.packed = std::move(packed);
  return out;
}

FastPipeline::Decoder rearrange_decoder(FullBodyDecoderImpl& d, const DecoderConfig& config) {
  FastPipeline::Decoder out;
  if (!d.post_quant_emb->weight.device().is_cpu() || !cpu_kernels::float32_available()) return out;
  auto& stack = *d.decoder_stacks[0]->as<TransformerStackImpl>();
  out.active = true;
  out.heads = config.heads;
  out.width = config.width;
  out.cond_w = conv_matrix(d.cond_encoder);
  out.cond_b = snapshot(d.cond_encoder->bias);
  out.frames_w = conv_matrix(d.sparse_up_conv);
  out.frames_b = snapshot(d.sparse_up_conv->bias);
  auto pack_linear = [](const nn::LinearImpl& l) { return pack_f32(l.weight, l.bias); };
  auto pack_seq = [&](const nn::Sequential& seq, size_t i) {
    return pack_linear(*seq->ptr(i)->as<nn::Linear>());
  };
  out.cond2 = pack_linear(*d.cond_encoder2);
  out.post_quant = pack_linear(*d.post_quant_emb);
  out.head = pack_linear(*stack.head);
  out.root1 = pack_seq(d.reg_root, 0);
  out.root2 = pack_seq(d.reg_root, 2);
  out.body1 = pack_seq(d.reg_body, 0);
  out.body2 = pack_seq(d.reg_body, 2);
  const double scale = std::pow(double(config.width / config.heads), -0.5);
  for (const auto& module : *stack.blocks) {
    auto& block = *module->as<TransformerBlockImpl>();
    FastPipeline::Decoder::Block b;
    b.ln1_w = snapshot(block.ln1->weight);
    b.ln1_b = snapshot(block.ln1->bias);
    b.ln2_w = snapshot(block.ln2->weight);
    b.ln2_b = snapshot(block.ln2->bias);
    const auto& attn = *block.attn;
    b.qkv = pack_f32(torch::cat({attn.query->weight * scale, attn.key->weight, attn.value->weight}),
                     torch::cat({attn.query->bias * scale, attn.key->bias, attn.value->bias}));
    b.proj = pack_linear(*attn.proj);
    b.fc1 = pack_seq(block.mlp, 0);
    b.fc2 = pack_seq(block.mlp, 2);
    out.blocks.push_back(std::move(b));
  }
  out.pe = snapshot(stack.pos[0]->as<PositionalEncodingImpl>()->pe);
  out.ln_f_w = snapshot(stack.ln_f->weight);
  out.ln_f_b = snapshot(stack.ln_f->bias);
  return out;
}

FastPipeline::Refiner rearrange_refiner(RefinerImpl& r) {
  FastPipeline::Refiner out;
  if (!r.linear->weight.device().is_cpu() || !cpu_kernels::float32_available()) return out;
  const auto& gru = r.refine_net;
  for (int64_t l = 0; l < gru->options.num_layers(); ++l) {
    const std::string n = std::to_string(l);
    auto parameter = [&](const std::string& name) { return gru->named_parameters()[name + n]; };
    out.layers.push_back({pack_f32(parameter("weight_ih_l"), parameter("bias_ih_l")),
                          pack_f32(parameter("weight_hh_l"), parameter("bias_hh_l"))});
  }
  out.linear = pack_f32(r.linear->weight, r.linear->bias);
  out.active = true;
  return out;
}

}  // namespace

RefinerOutput FastPipeline::Refiner::forward(const torch::Tensor& x, const torch::Tensor& hidden,
                                             RefinerImpl& module) const {
  if (!active) return module.forward(x, hidden);
  const int64_t B = x.size(0), T = x.size(1), H = layers.front().hidden.in;
  torch::Tensor state = hidden.defined()
                            ? hidden.to(torch::kFloat).clone(at::MemoryFormat::Contiguous)
                            : torch::zeros({int64_t(layers.size()), B, H}, x.options());
  torch::Tensor features = x;
  for (size_t l = 0; l < layers.size(); ++l) {
    // PyTorch's GRU: gates r, z, n; n = tanh(i_n + r (W_hn h + b_hn)); h' = (1 - z) n + z h.
    torch::Tensor projected = packed_linear(features, layers[l].input);  // (B, T, 3H)
    torch::Tensor h = state[int64_t(l)];
    std::vector<torch::Tensor> outputs;
    for (int64_t t = 0; t < T; ++t) {
      std::vector<torch::Tensor> i = projected.select(1, t).chunk(3, -1);
      std::vector<torch::Tensor> g = packed_linear(h, layers[l].hidden).chunk(3, -1);
      torch::Tensor reset = at::sigmoid(i[0] + g[0]), update = at::sigmoid(i[1] + g[1]);
      torch::Tensor candidate = at::tanh(i[2] + reset * g[2]);
      h = candidate + update * (h - candidate);
      outputs.push_back(h);
    }
    state[int64_t(l)].copy_(h);
    features = at::stack(outputs, 1);
  }
  return {x + packed_linear(features, linear), state};
}

torch::Tensor FastPipeline::Decoder::forward(const torch::Tensor& upper, const torch::Tensor& lower,
                                             const torch::Tensor& sparse,
                                             FullBodyDecoderImpl& module) const {
  if (!active) return module.forward(upper, lower, sparse);
  const int64_t B = sparse.size(0), N = sparse.size(1), hd = width / heads;
  torch::Tensor cond = mix_tokens(cond_w, cond_b, sparse.reshape({B * N, sparse.size(2), 18}));
  cond = mix_tokens(frames_w, frames_b, packed_linear(cond.reshape({B, N, -1}), cond2));
  torch::Tensor x = packed_linear(torch::cat({cond, upper, lower}, -1), post_quant);
  const int64_t T = x.size(1);
  x = x + pe.narrow(1, 0, T);
  for (const Block& b : blocks) {
    torch::Tensor qkv = packed_linear(at::layer_norm(x, {width}, b.ln1_w, b.ln1_b), b.qkv)
                            .view({B, T, 3, heads, hd})
                            .permute({2, 0, 3, 1, 4});
    torch::Tensor att = at::softmax(at::matmul(qkv[0], qkv[1].transpose(-2, -1)), -1);
    torch::Tensor y = at::matmul(att, qkv[2]).transpose(1, 2).reshape({B, T, width});
    x = packed_linear(y, b.proj, x);
    torch::Tensor h = at::gelu(packed_linear(at::layer_norm(x, {width}, b.ln2_w, b.ln2_b), b.fc1));
    x = packed_linear(h, b.fc2, x);
  }
  auto& stack = *module.decoder_stacks[0]->as<TransformerStackImpl>();
  x = packed_linear(at::layer_norm(stack.up_conv->forward(x), {width}, ln_f_w, ln_f_b), head);
  torch::Tensor root = packed_linear(at::relu(packed_linear(x, root1)), root2);
  torch::Tensor body = packed_linear(at::relu(packed_linear(x, body1)), body2);
  return torch::cat({root, body}, -1);
}

bool bf16_matmul_supported(const torch::Device& device) {
  if (device.is_cuda()) return true;
#if defined(__x86_64__) && defined(__GNUC__) && __GNUC__ >= 12
  return __builtin_cpu_supports("avx512bf16");
#else
  return false;
#endif
}

FastPipeline::FastPipeline(SageModelImpl& model, bool bf16)
    : model_(&model), bf16_(bf16), stamp_(parameter_stamp(model)) {
  torch::NoGradGuard no_grad;
  const auto& c = model.config();
  const torch::ScalarType dtype = bf16 ? torch::kBFloat16 : torch::kFloat;
  upper_ = rearrange(*model.diffusion_upper->denoiser_upper, c.diffusion,
                     model.diffusion_upper->scheduler(), c.vqvae.latent_dim, dtype);
  lower_ = rearrange(*model.diffusion_lower->denoiser_upper, c.diffusion,
                     model.diffusion_lower->scheduler(), c.vqvae.latent_dim, dtype);
  decoder_ = rearrange_decoder(*model.decoder, c.decoder);
  refiner_ = rearrange_refiner(*model.refiner);
}

bool FastPipeline::matches(const SageModelImpl& model, bool bf16) const {
  return &model == model_ && bf16 == bf16_ && parameter_stamp(model) == stamp_;
}

FastPipeline::Denoiser::FrameTerms FastPipeline::Denoiser::frame_terms(
    const torch::Tensor& condition, const torch::Tensor& upper) const {
  FrameTerms terms;
  torch::Tensor mixed = mix_tokens(sparse_up_w, sparse_up_b, condition);
  terms.condition =
      packed ? packed_linear(mixed, packed->down_cond) : at::linear(mixed, down_cond_w, down_b);
  if (lower)
    terms.upper =
        packed ? packed_linear(upper, packed->init_upper) : at::linear(upper, init_upper_w, init_b);
  return terms;
}

torch::Tensor FastPipeline::Denoiser::forward(const torch::Tensor& noisy, size_t step,
                                              const FrameTerms& terms) const {
  torch::Tensor latent;
  if (lower) {
    torch::Tensor noisy_part = packed ? packed_linear(noisy, packed->init_noisy, terms.upper)
                                      : terms.upper + at::linear(noisy, init_noisy_w);
    latent = mix_tokens(upper_align_w, upper_align_b, noisy_part);
  } else {
    latent = mix_tokens(align_w, align_b, noisy);
  }
  torch::Tensor x = packed ? packed_linear(latent, packed->down_latent, terms.condition)
                           : terms.condition + at::linear(latent, down_latent_w);
  const int64_t B = x.size(0), T = x.size(1), hd = width / heads;
  if (packed) {  // x is a fresh contiguous result of packed_linear: updated in place
    cpu_kernels::run_blocks(x.data_ptr<float>(), B, T, width, heads, packed->blocks, step,
                            at::get_num_threads());
    cpu_kernels::run_blocks(x.data_ptr<float>(), B, T, width, heads, packed->blocks_f32, step,
                            at::get_num_threads());
  }
  for (const Block& b : blocks) {
    torch::Tensor h = at::layer_norm(x, {width}, b.scale1[step], b.shift1[step], 1e-6);
    torch::Tensor qkv = linear_as(h, b.qkv_w, b.qkv_b).view({B, T, 3, heads, hd});
    torch::Tensor parts = qkv.permute({2, 0, 3, 1, 4});  // (3, B, H, T, hd)
    torch::Tensor att = at::softmax(at::matmul(parts[0], parts[1].transpose(-2, -1)), -1);
    torch::Tensor y = at::matmul(att, parts[2]).transpose(1, 2).reshape({B, T, width});
    x.addcmul_(linear_as(y, b.proj_w, b.proj_b), b.gate1[step]);
    h = at::layer_norm(x, {width}, b.scale2[step], b.shift2[step], 1e-6);
    torch::Tensor hidden = at::gelu(at::linear(h.to(dtype), b.fc1_w, b.fc1_b), "tanh");
    x.addcmul_(at::linear(hidden, b.fc2_w, b.fc2_b).to(torch::kFloat), b.gate2[step]);
  }
  return packed ? packed_linear(x, packed->last) : at::linear(x, last_w, last_b);
}

torch::Tensor FastPipeline::sample(LatentDiffusionImpl& diffusion, const Denoiser& denoiser,
                                   const torch::Tensor& sparse, const torch::Tensor& start,
                                   const torch::Tensor& upper,
                                   c10::optional<at::Generator> step_noise) {
  Denoiser::FrameTerms terms = denoiser.frame_terms(diffusion.condition(sparse), upper);
  const DdimScheduler& scheduler = diffusion.scheduler();
  torch::Tensor x = start.to(torch::kFloat);
  for (size_t s = 0; s < scheduler.timesteps().size(); ++s) {
    torch::Tensor z0 = denoiser.forward(x, s, terms);
    torch::Tensor noise;
    if (scheduler.eta() > 0) noise = draw_normal(x.sizes(), step_noise, x.options());
    x = scheduler.step(z0, scheduler.timesteps()[s], x, noise);
  }
  return x;
}

WindowPrediction FastPipeline::predict_windows(const torch::Tensor& sparse,
                                               const torch::Tensor& upper_start,
                                               const torch::Tensor& lower_start,
                                               c10::optional<at::Generator> step_noise,
                                               StageSeconds* seconds) {
  auto clock = std::chrono::steady_clock::now();
  auto lap = [&](double StageSeconds::*stage) {
    if (!seconds) return;
    const auto now = std::chrono::steady_clock::now();
    seconds->*stage += std::chrono::duration<double>(now - clock).count();
    clock = now;
  };
  WindowPrediction out;
  out.upper_latent =
      sample(*model_->diffusion_upper, upper_, sparse, upper_start, {}, step_noise);
  lap(&StageSeconds::upper);
  out.lower_latent =
      sample(*model_->diffusion_lower, lower_, sparse, lower_start, out.upper_latent, step_noise);
  lap(&StageSeconds::lower);
  out.motion = decoder_.forward(out.upper_latent, out.lower_latent, sparse, *model_->decoder);
  lap(&StageSeconds::decoder);
  return out;
}

}  // namespace sage::model
