#include "model/latent_diffusion.h"

#include <cmath>

#include "model/batch_shard.h"

namespace sage::model {

namespace nn = torch::nn;

torch::Tensor draw_normal(at::IntArrayRef sizes, c10::optional<at::Generator> generator,
                          const torch::TensorOptions& options) {
  return draw_batch_rows(sizes, [&](at::IntArrayRef whole) {
    if (!generator) return torch::randn(whole, options);
    torch::Tensor cpu = at::randn(whole, generator, options.device(generator->device()));
    return cpu.to(options.device());
  });
}

TimestepEmbedderImpl::TimestepEmbedderImpl(int64_t width, int64_t frequencies) : frequencies_(frequencies) {
  mlp = register_module("mlp",
                        nn::Sequential(nn::Linear(frequencies, width), nn::SiLU(), nn::Linear(width, width)));
}

torch::Tensor TimestepEmbedderImpl::frequency_embedding(const torch::Tensor& timesteps, int64_t dim) {
  const int64_t half = dim / 2;
  torch::Tensor freqs = torch::exp(-std::log(10000.0) * torch::arange(0, half, torch::kFloat) / double(half))
                            .to(timesteps.device());
  torch::Tensor args = timesteps.to(torch::kFloat).unsqueeze(1) * freqs.unsqueeze(0);
  return torch::cat({torch::cos(args), torch::sin(args)}, -1);
}

torch::Tensor TimestepEmbedderImpl::forward(const torch::Tensor& timesteps) {
  torch::Tensor freq = frequency_embedding(timesteps, frequencies_);
  return mlp->forward(freq.to(mlp->parameters()[0].dtype()));
}

DitAttentionImpl::DitAttentionImpl(int64_t width, int64_t heads) : heads_(heads) {
  qkv = register_module("qkv", nn::Linear(width, 3 * width));
  proj = register_module("proj", nn::Linear(width, width));
}

torch::Tensor DitAttentionImpl::forward(const torch::Tensor& x) {
  const int64_t B = x.size(0), T = x.size(1), C = x.size(2), hd = C / heads_;
  torch::Tensor parts = qkv(x).view({B, T, 3, heads_, hd}).permute({2, 0, 3, 1, 4});
  torch::Tensor q = parts[0], k = parts[1], v = parts[2];
  torch::Tensor att = torch::softmax(torch::matmul(q, k.transpose(-2, -1)) * std::pow(hd, -0.5), -1);
  return proj(torch::matmul(att, v).transpose(1, 2).reshape({B, T, C}));
}

DitMlpImpl::DitMlpImpl(int64_t width, int64_t hidden) {
  fc1 = register_module("fc1", nn::Linear(width, hidden));
  fc2 = register_module("fc2", nn::Linear(hidden, width));
}

torch::Tensor DitMlpImpl::forward(const torch::Tensor& x) { return fc2(torch::gelu(fc1(x), "tanh")); }

DitBlockImpl::DitBlockImpl(int64_t width, int64_t heads, int64_t mlp_ratio) : width_(width) {
  attn = register_module("attn", DitAttention(width, heads));
  mlp = register_module("mlp", DitMlp(width, mlp_ratio * width));
  adaLN_modulation =
      register_module("adaLN_modulation", nn::Sequential(nn::SiLU(), nn::Linear(width, 6 * width)));
}

torch::Tensor DitBlockImpl::forward(const torch::Tensor& x, const torch::Tensor& c) {
  std::vector<torch::Tensor> m = adaLN_modulation->forward(c).chunk(6, 1);
  auto modulate = [&](const torch::Tensor& h, const torch::Tensor& shift, const torch::Tensor& scale) {
    torch::Tensor n = torch::layer_norm(h, {width_}, {}, {}, 1e-6);
    return n * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1);
  };
  torch::Tensor h = x + m[2].unsqueeze(1) * attn(modulate(x, m[0], m[1]));
  return h + m[5].unsqueeze(1) * mlp(modulate(h, m[3], m[4]));
}

DenoiserImpl::DenoiserImpl(const engine::DiffusionConfig& c, int64_t layers, int64_t window,
                           int64_t latent_dim, bool lower)
    : lower_(lower) {
  const int64_t half = window / 2;
  embed_timestep = register_module("embed_timestep", TimestepEmbedder(c.width, c.timestep_frequencies));
  sparse_up_conv = register_module("sparse_up_conv", nn::Conv1d(nn::Conv1dOptions(window, half, 1)));
  if (lower) {
    down_dim_init = register_module("down_dim_init", nn::Linear(2 * latent_dim, latent_dim));
    upper_align_net = register_module("upper_align_net", nn::Conv1d(nn::Conv1dOptions(half, half, 1)));
  } else {
    align_net = register_module("align_net", nn::Conv1d(nn::Conv1dOptions(half, half, 1)));
  }
  down_dim = register_module("down_dim", nn::Linear(c.width + latent_dim, c.width));
  blocks = register_module("blocks", nn::ModuleList());
  for (int64_t i = 0; i < layers; ++i) blocks->push_back(DitBlock(c.width, c.heads, c.mlp_ratio));
  last = register_module("last", nn::Linear(c.width, latent_dim));
  embed_timestep->init_weights();
}

void TimestepEmbedderImpl::init_weights() {
  torch::NoGradGuard no_grad;
  for (int idx : {0, 2}) mlp[idx]->as<nn::Linear>()->weight.normal_(0.0, 0.02);
}

torch::Tensor DenoiserImpl::forward(const torch::Tensor& noisy, const torch::Tensor& timesteps,
                                    const torch::Tensor& condition, const torch::Tensor& upper) {
  torch::Tensor t_emb = embed_timestep(timesteps);
  torch::Tensor cond = sparse_up_conv(condition);  // frames as channels: (B, N/2, W)
  torch::Tensor latent;
  if (lower_) {
    TORCH_CHECK(upper.defined(), "lower denoiser: upper latents required");
    latent = upper_align_net(down_dim_init(torch::cat({upper, noisy}, -1)));
  } else {
    latent = align_net(noisy);
  }
  torch::Tensor x = down_dim(torch::cat({cond, latent}, -1));
  for (const auto& block : *blocks) x = block->as<DitBlock>()->forward(x, t_emb);
  return last(x);
}

LatentDiffusionImpl::LatentDiffusionImpl(const engine::ModelConfig& config, bool lower)
    : config_(config.diffusion),
      scheduler_(config.diffusion),
      latent_dim_(config.vqvae.latent_dim),
      sparse_joints_(int64_t(config.sparse_joints.size())) {
  const auto& c = config.diffusion;
  cond_encoder =
      register_module("cond_encoder", nn::Conv1d(nn::Conv1dOptions(sparse_joints_, c.condition_rows, 1)));
  cond_encoder2 = register_module("cond_encoder2", nn::Linear(c.condition_rows * 18, c.width));
  denoiser_upper = register_module("denoiser_upper", Denoiser(c, lower ? c.lower_layers : c.upper_layers,
                                                              config.window, latent_dim_, lower));
}

torch::Tensor LatentDiffusionImpl::condition(const torch::Tensor& sparse) {
  const int64_t B = sparse.size(0), N = sparse.size(1), rows = config_.condition_rows;
  torch::Tensor inter = cond_encoder(sparse.reshape({B * N, sparse_joints_, 18}));
  if (is_training() && config_.condition_mask_rows > 0) {
    torch::Tensor picked = draw_batch_rows({B, config_.condition_mask_rows}, [&](at::IntArrayRef whole) {
      return torch::randint(rows, whole, sparse.options().dtype(torch::kLong));
    });
    torch::Tensor mask = torch::zeros({B, rows}, sparse.options().dtype(torch::kBool));
    mask.scatter_(1, picked, true);
    torch::Tensor keep = mask.view({B, 1, rows, 1}).expand({B, N, rows, 18});
    inter = torch::where(keep, torch::full({}, config_.condition_mask_value, inter.options()),
                         inter.view({B, N, rows, 18}));
  }
  return cond_encoder2(inter.reshape({B, N, rows * 18}));
}

torch::Tensor LatentDiffusionImpl::forward(const torch::Tensor& clean, const torch::Tensor& sparse,
                                           const torch::Tensor& upper,
                                           c10::optional<at::Generator> generator) {
  const int64_t B = clean.size(0);
  torch::Tensor cond = condition(sparse);
  torch::Tensor noise = draw_normal(clean.sizes(), generator, clean.options());
  auto long_options = clean.options().dtype(torch::kLong);
  torch::Tensor t = draw_batch_rows({B}, [&](at::IntArrayRef whole) {
    return generator
               ? at::randint(config_.train_steps, whole, generator, long_options.device(generator->device()))
                     .to(clean.device())
               : torch::randint(config_.train_steps, whole, long_options);
  });
  torch::Tensor noisy = scheduler_.add_noise(clean, noise, t);
  return denoise(noisy, t, cond, upper);
}

torch::Tensor LatentDiffusionImpl::denoise(const torch::Tensor& noisy, const torch::Tensor& timesteps,
                                           const torch::Tensor& condition, const torch::Tensor& upper) {
  return denoiser_upper(noisy, timesteps, condition, upper);
}

torch::Tensor LatentDiffusionImpl::sample(const torch::Tensor& sparse, const torch::Tensor& start,
                                          const torch::Tensor& upper,
                                          c10::optional<at::Generator> step_noise) {
  torch::Tensor cond = condition(sparse);
  torch::Tensor x = start;
  for (int64_t t : scheduler_.timesteps()) {
    torch::Tensor ts = torch::full({x.size(0)}, t, x.options().dtype(torch::kLong));
    torch::Tensor z0 = denoise(x, ts, cond, upper);
    torch::Tensor noise;
    if (scheduler_.eta() > 0) noise = draw_normal(x.sizes(), step_noise, x.options());
    x = scheduler_.step(z0, t, x, noise);
  }
  return x;
}

}  // namespace sage::model
