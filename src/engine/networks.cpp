#include "engine/networks.h"

#include <algorithm>
#include <cmath>

namespace sage::engine {
namespace {

std::vector<float> copy_of(const Weights& w, const std::string& name, const std::vector<int64_t>& shape) {
  return w.get(name, shape).values;
}

// Columns [c0, c0 + n) of a (rows, cols) matrix.
std::vector<float> columns(const float* m, int64_t rows, int64_t cols, int64_t c0, int64_t n) {
  std::vector<float> out(static_cast<size_t>(rows * n));
  for (int64_t r = 0; r < rows; ++r) std::copy(m + r * cols + c0, m + r * cols + c0 + n, out.begin() + r * n);
  return out;
}

// The Linear module `name` (name.weight (out, in), name.bias (out) when `bias`).
Linear linear(const Weights& w, const std::string& name, int64_t out, int64_t in, Backend backend,
              bool bias = true) {
  return Linear(w.values(name + ".weight", {out, in}), bias ? w.values(name + ".bias", {out}) : nullptr, out,
                in, backend);
}

// A kernel-1 Conv1d's weight (out, in, 1) as the (out, in) matrix that mixes tokens.
std::vector<float> conv_matrix(const Weights& w, const std::string& name, int64_t out, int64_t in) {
  return copy_of(w, name + ".weight", {out, in, 1});
}

void add_scaled(float* x, const float* gate, const float* y, int64_t rows, int64_t width) {
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t c = 0; c < width; ++c) x[r * width + c] += gate[c] * y[r * width + c];
}

float sigmoid(float v) { return 1.0f / (1.0f + std::exp(-v)); }

}  // namespace

// --- DitStack

DitStack::DitStack(const Weights& w, const std::string& prefix, const DiffusionConfig& c, int64_t layers,
                   const Ddim& ddim, Backend backend) {
  const int64_t W = c.width, F = c.timestep_frequencies, half = F / 2, hidden = c.mlp_ratio * W;
  // The timestep embedding of every DDIM step: sinusoids as LibTorch computes them in float32,
  // then mlp.0, SiLU, mlp.2 (built first: their shapes check the sizes the buffers take).
  const Linear mlp0 = linear(w, prefix + "embed_timestep.mlp.0", W, F, Backend::Generic);
  const Linear mlp2 = linear(w, prefix + "embed_timestep.mlp.2", W, W, Backend::Generic);
  const std::vector<int64_t>& steps = ddim.timesteps();
  const int64_t S = int64_t(steps.size());
  std::vector<float> frequencies(static_cast<size_t>(S * F));
  const float log_base = float(-std::log(10000.0));
  for (int64_t s = 0; s < S; ++s)
    for (int64_t i = 0; i < half; ++i) {
      const float f = std::exp(log_base * float(i) / float(half));
      const float arg = float(steps[size_t(s)]) * f;
      frequencies[size_t(s * F + i)] = std::cos(arg);
      frequencies[size_t(s * F + half + i)] = std::sin(arg);
    }
  std::vector<float> embedding(static_cast<size_t>(S * W)), hidden_embedding(embedding.size());
  mlp0.apply(frequencies.data(), S, hidden_embedding.data(), false, 1);
  silu(hidden_embedding.data(), S * W);
  mlp2.apply(hidden_embedding.data(), S, embedding.data(), false, 1);
  silu(embedding.data(), S * W);  // adaLN_modulation = Linear(SiLU(c))

  const float scale = float(std::pow(double(W / c.heads), -0.5));
  std::vector<std::vector<float>> scaled_qkv;  // (3 W, W) then (3 W) per block
  scaled_qkv.reserve(size_t(2 * layers));      // references into it stay valid
  std::vector<DitBlockWeights> blocks;
  for (int64_t b = 0; b < layers; ++b) {
    const std::string p = prefix + "blocks." + std::to_string(b) + ".";
    std::vector<float>& qkv_w = scaled_qkv.emplace_back(copy_of(w, p + "attn.qkv.weight", {3 * W, W}));
    std::vector<float>& qkv_b = scaled_qkv.emplace_back(copy_of(w, p + "attn.qkv.bias", {3 * W}));
    for (int64_t i = 0; i < W * W; ++i) qkv_w[size_t(i)] *= scale;
    for (int64_t i = 0; i < W; ++i) qkv_b[size_t(i)] *= scale;
    std::vector<float> m(static_cast<size_t>(S * 6 * W));
    linear(w, p + "adaLN_modulation.1", 6 * W, W, Backend::Generic)
        .apply(embedding.data(), S, m.data(), false, 1);
    std::vector<std::vector<float>> modulation;
    for (int64_t s = 0; s < S; ++s) {
      std::vector<float> step(m.begin() + s * 6 * W, m.begin() + (s + 1) * 6 * W);
      for (int64_t i = 0; i < W; ++i) {  // 1 + scale of both LayerNorms
        step[size_t(W + i)] += 1.0f;
        step[size_t(4 * W + i)] += 1.0f;
      }
      modulation.push_back(std::move(step));
    }
    blocks.push_back({qkv_w.data(), qkv_b.data(), w.values(p + "attn.proj.weight", {W, W}),
                      w.values(p + "attn.proj.bias", {W}), w.values(p + "mlp.fc1.weight", {hidden, W}),
                      w.values(p + "mlp.fc1.bias", {hidden}), w.values(p + "mlp.fc2.weight", {W, hidden}),
                      w.values(p + "mlp.fc2.bias", {W}), std::move(modulation)});
  }
  *this = DitStack({W, c.heads, hidden}, std::move(blocks), backend);
}

DitStack::DitStack(const DitShape& shape, std::vector<DitBlockWeights> blocks, Backend backend)
    : shape_(shape) {
  const BackendTable& table = backend_table(backend);
  if (table.dit_stack && table.dit_stack_supports(shape)) {
    fused_ = table.pack_dit_stack(shape, std::move(blocks));
    run_fused_ = table.dit_stack;
    return;
  }
  const int64_t W = shape.width, hidden = shape.hidden;
  for (DitBlockWeights& b : blocks)
    blocks_.push_back({Linear(b.qkv, b.qkv_bias, 3 * W, W, backend),
                       Linear(b.proj, b.proj_bias, W, W, backend),
                       Linear(b.fc1, b.fc1_bias, hidden, W, backend),
                       Linear(b.fc2, b.fc2_bias, W, hidden, backend), std::move(b.modulation)});
}

void DitStack::run(float* x, int64_t batch, int64_t tokens, size_t step, int threads) const {
  if (fused_) return run_fused_(*fused_, x, batch, tokens, step, threads);
  if (blocks_.empty()) return;
  const int64_t W = shape_.width, rows = batch * tokens, hidden = shape_.hidden;
  ScratchScope scratch;
  std::vector<float>&h = scratch.zeros(size_t(rows * W)), &qkv = scratch.zeros(size_t(rows * 3 * W)),
  &y = scratch.zeros(size_t(rows * W)), &t = scratch.zeros(size_t(rows * W)),
  &f = scratch.zeros(size_t(rows * hidden));
  auto modulate = [&](const float* shift, const float* scale) {
    layer_norm(x, rows, W, nullptr, nullptr, 1e-6f, h.data());
    for (int64_t r = 0; r < rows; ++r)
      for (int64_t c = 0; c < W; ++c) h[size_t(r * W + c)] = h[size_t(r * W + c)] * scale[c] + shift[c];
  };
  for (const Block& b : blocks_) {
    const float* m = b.modulation[step].data();
    modulate(m, m + W);
    b.qkv.apply(h.data(), rows, qkv.data(), false, threads);
    attention(qkv.data(), batch, tokens, W, shape_.heads, y.data());
    b.proj.apply(y.data(), rows, t.data(), false, threads);
    add_scaled(x, m + 2 * W, t.data(), rows, W);
    modulate(m + 3 * W, m + 4 * W);
    b.fc1.apply(h.data(), rows, f.data(), false, threads);
    gelu_tanh(f.data(), rows * hidden);
    b.fc2.apply(f.data(), rows, t.data(), false, threads);
    add_scaled(x, m + 5 * W, t.data(), rows, W);
  }
}

// --- Diffusion

Diffusion::Diffusion(const Weights& w, const std::string& prefix, const ModelConfig& config, bool lower,
                     Backend backend)
    : lower_(lower),
      window_(config.window),
      joints_(int64_t(config.sparse_joints.size())),
      rows_(config.diffusion.condition_rows),
      width_(config.diffusion.width),
      latent_(config.vqvae.latent_dim),
      ddim_(config.diffusion) {
  const int64_t N = window_, half = N / 2, W = width_, D = latent_;
  cond_w_ = conv_matrix(w, prefix + "cond_encoder", rows_, joints_);
  cond_b_ = copy_of(w, prefix + "cond_encoder.bias", {rows_});
  cond2_ = linear(w, prefix + "cond_encoder2", W, rows_ * 18, backend);
  const std::string d = prefix + "denoiser_upper.";
  up_w_ = conv_matrix(w, d + "sparse_up_conv", half, N);
  up_b_ = copy_of(w, d + "sparse_up_conv.bias", {half});
  const float* down = w.values(d + "down_dim.weight", {W, W + D});
  down_cond_ =
      Linear(columns(down, W, W + D, 0, W).data(), w.values(d + "down_dim.bias", {W}), W, W, backend);
  down_latent_ = Linear(columns(down, W, W + D, W, D).data(), nullptr, W, D, backend);
  const std::string align = lower ? "upper_align_net" : "align_net";
  align_w_ = conv_matrix(w, d + align, half, half);
  align_b_ = copy_of(w, d + align + ".bias", {half});
  if (lower) {
    const float* init = w.values(d + "down_dim_init.weight", {D, 2 * D});
    init_upper_ =
        Linear(columns(init, D, 2 * D, 0, D).data(), w.values(d + "down_dim_init.bias", {D}), D, D, backend);
    init_noisy_ = Linear(columns(init, D, 2 * D, D, D).data(), nullptr, D, D, backend);
  }
  last_ = linear(w, d + "last", D, W, backend);
  stack_ = DitStack(w, d, config.diffusion,
                    lower ? config.diffusion.lower_layers : config.diffusion.upper_layers, ddim_, backend);
}

Diffusion::WindowTerms Diffusion::window_terms(const float* sparse, int64_t batch, const float* upper,
                                               int threads, ScratchScope& owner) const {
  const int64_t N = window_, half = N / 2;
  WindowTerms terms{&owner.zeros(size_t(batch * half * width_)), nullptr};
  if (lower_) terms.upper = &owner.zeros(size_t(batch * half * latent_));
  ScratchScope scratch;
  std::vector<float>&encoded = scratch.zeros(size_t(batch * N * rows_ * 18)),
  &condition = scratch.zeros(size_t(batch * N * width_)),
  &mixed = scratch.zeros(size_t(batch * half * width_));
  mix_tokens(cond_w_.data(), cond_b_.data(), rows_, joints_, sparse, batch * N, 18, encoded.data());
  cond2_.apply(encoded.data(), batch * N, condition.data(), false, threads);
  mix_tokens(up_w_.data(), up_b_.data(), half, N, condition.data(), batch, width_, mixed.data());
  down_cond_.apply(mixed.data(), batch * half, terms.condition->data(), false, threads);
  if (lower_) init_upper_.apply(upper, batch * half, terms.upper->data(), false, threads);
  return terms;
}

void Diffusion::predict(const WindowTerms& terms, int64_t batch, const float* noisy, size_t step, float* z0,
                        int threads) const {
  const int64_t half = window_ / 2, rows = batch * half;
  ScratchScope scratch;
  std::vector<float>& latent = scratch.zeros(size_t(rows * latent_));
  if (lower_) {
    std::vector<float>& joined = scratch.copy(terms.upper->data(), terms.upper->data() + terms.upper->size());
    init_noisy_.apply(noisy, rows, joined.data(), true, threads);
    mix_tokens(align_w_.data(), align_b_.data(), half, half, joined.data(), batch, latent_, latent.data());
  } else {
    mix_tokens(align_w_.data(), align_b_.data(), half, half, noisy, batch, latent_, latent.data());
  }
  std::vector<float>& x =
      scratch.copy(terms.condition->data(), terms.condition->data() + terms.condition->size());
  down_latent_.apply(latent.data(), rows, x.data(), true, threads);
  stack_.run(x.data(), batch, half, step, threads);
  last_.apply(x.data(), rows, z0, false, threads);
}

void Diffusion::denoise(const float* sparse, int64_t batch, const float* upper, const float* noisy,
                        size_t step, float* z0, int threads) const {
  ScratchScope scratch;
  predict(window_terms(sparse, batch, upper, threads, scratch), batch, noisy, step, z0, threads);
}

void Diffusion::sample(const float* sparse, int64_t batch, const float* upper, float* x,
                       NormalSource* step_noise, int threads) const {
  ScratchScope scratch;
  const WindowTerms terms = window_terms(sparse, batch, upper, threads, scratch);
  const int64_t n = batch * (window_ / 2) * latent_;
  std::vector<float>&z0 = scratch.zeros(static_cast<size_t>(n)),
  &noise = scratch.zeros(ddim_.eta() > 0 ? static_cast<size_t>(n) : 0);
  const std::vector<int64_t>& steps = ddim_.timesteps();
  for (size_t s = 0; s < steps.size(); ++s) {
    predict(terms, batch, x, s, z0.data(), threads);
    if (ddim_.eta() > 0) {
      if (!step_noise) throw std::logic_error("Diffusion::sample: eta > 0 needs a noise source");
      step_noise->fill(noise.data(), n, 1.0f);
    }
    ddim_.step(z0.data(), steps[s], x, noise.data(), n);
  }
}

// --- Decoder

Decoder::Decoder(const Weights& w, const std::string& prefix, const ModelConfig& config, Backend backend)
    : window_(config.window),
      joints_(int64_t(config.sparse_joints.size())),
      rows_(config.decoder.condition_rows),
      width_(config.decoder.width),
      heads_(config.decoder.heads),
      latent_(config.vqvae.latent_dim),
      motion_(config.motion_dim()) {
  const auto& c = config.decoder;
  const int64_t N = window_, half = N / 2, W = width_, hidden = c.mlp_ratio * W;
  cond_w_ = conv_matrix(w, prefix + "cond_encoder", rows_, joints_);
  cond_b_ = copy_of(w, prefix + "cond_encoder.bias", {rows_});
  cond2_ = linear(w, prefix + "cond_encoder2", c.condition_dim, rows_ * 18, backend);
  up_w_ = conv_matrix(w, prefix + "sparse_up_conv", half, N);
  up_b_ = copy_of(w, prefix + "sparse_up_conv.bias", {half});
  post_quant_ = linear(w, prefix + "post_quant_emb", W, c.condition_dim + 2 * latent_, backend);
  const std::string s = prefix + "decoder_stacks.0.";
  const float scale = float(1.0 / std::sqrt(double(W / heads_)));
  for (int64_t b = 0; b < c.layers; ++b) {
    const std::string p = s + "blocks." + std::to_string(b) + ".";
    Block block;
    block.ln1_w = copy_of(w, p + "ln1.weight", {W});
    block.ln1_b = copy_of(w, p + "ln1.bias", {W});
    block.ln2_w = copy_of(w, p + "ln2.weight", {W});
    block.ln2_b = copy_of(w, p + "ln2.bias", {W});
    std::vector<float> qkv_w, qkv_b;
    for (const char* part : {"query", "key", "value"}) {
      std::vector<float> pw = copy_of(w, p + "attn." + part + ".weight", {W, W});
      std::vector<float> pb = copy_of(w, p + "attn." + part + ".bias", {W});
      if (std::string(part) == "query") {
        for (float& v : pw) v *= scale;
        for (float& v : pb) v *= scale;
      }
      qkv_w.insert(qkv_w.end(), pw.begin(), pw.end());
      qkv_b.insert(qkv_b.end(), pb.begin(), pb.end());
    }
    block.qkv = Linear(qkv_w.data(), qkv_b.data(), 3 * W, W, backend);
    block.proj = linear(w, p + "attn.proj", W, W, backend);
    block.fc1 = linear(w, p + "mlp.0", hidden, W, backend);
    block.fc2 = linear(w, p + "mlp.2", W, hidden, backend);
    blocks_.push_back(std::move(block));
  }
  const Array& pe = w.get(s + "pos.0.pe", {1, c.max_length, W});
  pe_.assign(pe.values.begin(), pe.values.begin() + half * W);
  // up_conv: ConvTranspose1d (in, out, 3) as one product giving Y_k = x W_k for k = 0, 1, 2.
  const float* up = w.values(s + "up_conv.conv.weight", {W, W, 3});
  std::vector<float> up_rows(size_t(3 * W * W));
  for (int64_t k = 0; k < 3; ++k)
    for (int64_t o = 0; o < W; ++o)
      for (int64_t i = 0; i < W; ++i) up_rows[size_t((k * W + o) * W + i)] = up[(i * W + o) * 3 + k];
  up_conv_ = Linear(up_rows.data(), nullptr, 3 * W, W, backend);
  up_conv_b_ = copy_of(w, s + "up_conv.conv.bias", {W});
  ln_f_w_ = copy_of(w, s + "ln_f.weight", {W});
  ln_f_b_ = copy_of(w, s + "ln_f.bias", {W});
  head_ = linear(w, s + "head", W, W, backend, /*bias=*/false);
  root1_ = linear(w, prefix + "reg_root.0", W, W, backend);
  root2_ = linear(w, prefix + "reg_root.2", 6, W, backend);
  body1_ = linear(w, prefix + "reg_body.0", W, W, backend);
  body2_ = linear(w, prefix + "reg_body.2", motion_ - 6, W, backend);
}

void Decoder::forward(const float* upper, const float* lower, const float* sparse, int64_t batch,
                      bool last_only, float* motion, int threads) const {
  const int64_t N = window_, T = N / 2, W = width_, C = cond2_.out(), D = latent_;
  const int64_t rows = batch * T, hidden = blocks_.empty() ? 0 : blocks_.front().fc1.out();
  ScratchScope scratch;
  std::vector<float>&encoded = scratch.zeros(size_t(batch * N * rows_ * 18)),
  &condition = scratch.zeros(size_t(batch * N * C)), &mixed = scratch.zeros(size_t(rows * C));
  mix_tokens(cond_w_.data(), cond_b_.data(), rows_, joints_, sparse, batch * N, 18, encoded.data());
  cond2_.apply(encoded.data(), batch * N, condition.data(), false, threads);
  mix_tokens(up_w_.data(), up_b_.data(), T, N, condition.data(), batch, C, mixed.data());
  std::vector<float>& joined = scratch.zeros(size_t(rows * (C + 2 * D)));
  for (int64_t r = 0; r < rows; ++r) {
    float* out = joined.data() + r * (C + 2 * D);
    std::copy(mixed.begin() + r * C, mixed.begin() + (r + 1) * C, out);
    std::copy(upper + r * D, upper + (r + 1) * D, out + C);
    std::copy(lower + r * D, lower + (r + 1) * D, out + C + D);
  }
  std::vector<float>& x = scratch.zeros(size_t(rows * W));
  post_quant_.apply(joined.data(), rows, x.data(), false, threads);
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t c = 0; c < W; ++c) x[size_t(r * W + c)] += pe_[size_t((r % T) * W + c)];
  std::vector<float>&h = scratch.zeros(size_t(rows * W)), &qkv = scratch.zeros(size_t(rows * 3 * W)),
  &y = scratch.zeros(size_t(rows * W)), &f = scratch.zeros(size_t(rows * hidden));
  for (const Block& b : blocks_) {
    layer_norm(x.data(), rows, W, b.ln1_w.data(), b.ln1_b.data(), 1e-5f, h.data());
    b.qkv.apply(h.data(), rows, qkv.data(), false, threads);
    attention(qkv.data(), batch, T, W, heads_, y.data());
    b.proj.apply(y.data(), rows, x.data(), true, threads);
    layer_norm(x.data(), rows, W, b.ln2_w.data(), b.ln2_b.data(), 1e-5f, h.data());
    b.fc1.apply(h.data(), rows, f.data(), false, threads);
    gelu_erf(f.data(), rows * hidden);
    b.fc2.apply(f.data(), rows, x.data(), true, threads);
  }
  // up_conv: out[2t] = Y_1[t] + b, out[2t + 1] = Y_2[t] + Y_0[t + 1] + b (Y_0[T] = 0).
  std::vector<float>& ys = scratch.zeros(size_t(rows * 3 * W));
  up_conv_.apply(x.data(), rows, ys.data(), false, threads);
  const int64_t frames = last_only ? 1 : N;
  std::vector<float>& up = scratch.zeros(size_t(batch * frames * W));
  for (int64_t item = 0; item < batch; ++item)
    for (int64_t p = last_only ? N - 1 : 0; p < N; ++p) {
      const int64_t t = p / 2;
      const float* yt = ys.data() + (item * T + t) * 3 * W;
      float* out = up.data() + (item * frames + (last_only ? 0 : p)) * W;
      for (int64_t c = 0; c < W; ++c) {
        float v = up_conv_b_[size_t(c)] + (p % 2 == 0 ? yt[W + c] : yt[2 * W + c]);
        if (p % 2 == 1 && t + 1 < T) v += yt[3 * W + c];  // Y_0 of the next token
        out[c] = v;
      }
    }
  const int64_t out_rows = batch * frames;
  layer_norm(up.data(), out_rows, W, ln_f_w_.data(), ln_f_b_.data(), 1e-5f, up.data());
  std::vector<float>&features = scratch.zeros(size_t(out_rows * W)),
  &mid = scratch.zeros(size_t(out_rows * W)), &root = scratch.zeros(size_t(out_rows * 6)),
  &body = scratch.zeros(size_t(out_rows * (motion_ - 6)));
  head_.apply(up.data(), out_rows, features.data(), false, threads);
  root1_.apply(features.data(), out_rows, mid.data(), false, threads);
  relu(mid.data(), out_rows * W);
  root2_.apply(mid.data(), out_rows, root.data(), false, threads);
  body1_.apply(features.data(), out_rows, mid.data(), false, threads);
  relu(mid.data(), out_rows * W);
  body2_.apply(mid.data(), out_rows, body.data(), false, threads);
  for (int64_t r = 0; r < out_rows; ++r) {
    std::copy(root.begin() + r * 6, root.begin() + (r + 1) * 6, motion + r * motion_);
    std::copy(body.begin() + r * (motion_ - 6), body.begin() + (r + 1) * (motion_ - 6),
              motion + r * motion_ + 6);
  }
}

// --- Refiner

Refiner::Refiner(const Weights& w, const std::string& prefix, const ModelConfig& config, Backend backend)
    : hidden_(config.refiner.hidden), motion_(config.motion_dim()) {
  const int64_t H = hidden_;
  for (int64_t l = 0; l < config.refiner.layers; ++l) {
    const std::string n = std::to_string(l), g = prefix + "refine_net.";
    const int64_t in = l == 0 ? motion_ : H;
    layers_.push_back({Linear(w.values(g + "weight_ih_l" + n, {3 * H, in}),
                              w.values(g + "bias_ih_l" + n, {3 * H}), 3 * H, in, backend),
                       Linear(w.values(g + "weight_hh_l" + n, {3 * H, H}),
                              w.values(g + "bias_hh_l" + n, {3 * H}), 3 * H, H, backend)});
  }
  linear_ = linear(w, prefix + "linear", motion_, H, backend);
}

void Refiner::forward(const float* x, int64_t frames, float* hidden, float* refined, int threads) const {
  const int64_t H = hidden_;
  ScratchScope scratch;
  std::vector<float>&features = scratch.copy(x, x + frames * motion_),
  &projected = scratch.zeros(size_t(frames * 3 * H)), &outputs = scratch.zeros(size_t(frames * H)),
  &gates = scratch.zeros(size_t(3 * H));
  for (size_t l = 0; l < layers_.size(); ++l) {
    layers_[l].input.apply(features.data(), frames, projected.data(), false, threads);
    float* h = hidden + l * H;
    for (int64_t t = 0; t < frames; ++t) {
      layers_[l].recurrent.apply(h, 1, gates.data(), false, threads);
      const float* i = projected.data() + t * 3 * H;
      for (int64_t c = 0; c < H; ++c) {
        const float reset = sigmoid(i[c] + gates[size_t(c)]);
        const float update = sigmoid(i[H + c] + gates[size_t(H + c)]);
        const float candidate = std::tanh(i[2 * H + c] + reset * gates[size_t(2 * H + c)]);
        h[c] = candidate + update * (h[c] - candidate);
      }
      std::copy(h, h + H, outputs.begin() + t * H);
    }
    features.assign(outputs.begin(), outputs.end());
  }
  std::copy(x, x + frames * motion_, refined);
  linear_.apply(features.data(), frames, refined, true, threads);
}

}  // namespace sage::engine
