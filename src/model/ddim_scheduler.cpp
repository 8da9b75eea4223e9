#include "model/ddim_scheduler.h"

#include <algorithm>
#include <cmath>

namespace sage::model {
namespace {

// Betas in double precision, then float32 as diffusers does.
torch::Tensor make_betas(const DiffusionConfig& c) {
  const int64_t n = c.train_steps;
  if (c.beta_schedule == "linear")
    return torch::linspace(c.beta_start, c.beta_end, n, torch::kFloat);
  if (c.beta_schedule == "scaled_linear")
    return torch::linspace(std::sqrt(c.beta_start), std::sqrt(c.beta_end), n, torch::kFloat).pow(2);
  auto alpha_bar = [](double u) {
    double v = std::cos((u + 0.008) / 1.008 * M_PI / 2);
    return v * v;
  };
  std::vector<float> betas(n);
  for (int64_t i = 0; i < n; ++i)
    betas[i] = float(std::min(1 - alpha_bar(double(i + 1) / n) / alpha_bar(double(i) / n), 0.999));
  return torch::tensor(betas, torch::kFloat);
}

}  // namespace

DdimScheduler::DdimScheduler(const DiffusionConfig& c)
    : step_ratio_(c.train_steps / c.inference_steps), eta_(c.eta) {
  alphas_cumprod_ = torch::cumprod(1.0 - make_betas(c), 0);
  for (int64_t i = c.inference_steps - 1; i >= 0; --i) timesteps_.push_back(i * step_ratio_);
}

int64_t DdimScheduler::previous_timestep(int64_t t) const { return t - step_ratio_; }

float DdimScheduler::alphabar(int64_t t) const {
  // Past t = 0 the released configuration (set_alpha_to_one false) uses ab_0.
  return alphas_cumprod_[std::max<int64_t>(t, 0)].item<float>();
}

torch::Tensor DdimScheduler::add_noise(const torch::Tensor& z0, const torch::Tensor& noise,
                                       const torch::Tensor& timesteps) const {
  torch::Tensor ab = alphas_cumprod_.to(z0.device()).index_select(0, timesteps.to(z0.device()));
  std::vector<int64_t> shape(z0.dim(), 1);
  shape[0] = -1;
  ab = ab.to(z0.dtype()).view(shape);
  return ab.sqrt() * z0 + (1 - ab).sqrt() * noise;
}

torch::Tensor DdimScheduler::step(const torch::Tensor& z0_hat, int64_t t, const torch::Tensor& x,
                                  const torch::Tensor& noise) const {
  const float ab_t = alphabar(t);
  const float ab_prev = alphabar(previous_timestep(t));
  const float beta_t = 1.0f - ab_t;
  torch::Tensor eps = (x - std::sqrt(ab_t) * z0_hat) / std::sqrt(beta_t);
  float std_dev = 0.0f;
  if (eta_ > 0) {
    float variance = (1.0f - ab_prev) / beta_t * (1.0f - ab_t / ab_prev);
    std_dev = float(eta_) * std::sqrt(variance);
  }
  torch::Tensor prev = std::sqrt(ab_prev) * z0_hat +
                       std::sqrt(std::max(0.0f, 1.0f - ab_prev - std_dev * std_dev)) * eps;
  if (std_dev > 0) {
    TORCH_CHECK(noise.defined(), "DDIM step with eta > 0 needs noise");
    prev = prev + std_dev * noise;
  }
  return prev;
}

}  // namespace sage::model
