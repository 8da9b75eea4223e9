#include "engine/ddim.h"

#include <algorithm>
#include <cmath>

namespace sage::engine {
namespace {

// torch.linspace in float32: from the start below the middle, from the end above it.
std::vector<float> linspace(float start, float end, int64_t n) {
  std::vector<float> out(static_cast<size_t>(n));
  const float step = n > 1 ? (end - start) / float(n - 1) : 0.0f;
  for (int64_t i = 0; i < n; ++i)
    out[size_t(i)] = i < n / 2 ? start + step * float(i) : end - step * float(n - 1 - i);
  return out;
}

// Betas as diffusers makes them (the cosine one in double precision, then float32).
std::vector<float> make_betas(const DiffusionConfig& c) {
  const int64_t n = c.train_steps;
  if (c.beta_schedule == "linear") return linspace(float(c.beta_start), float(c.beta_end), n);
  if (c.beta_schedule == "scaled_linear") {
    std::vector<float> b = linspace(std::sqrt(float(c.beta_start)), std::sqrt(float(c.beta_end)), n);
    for (float& v : b) v = v * v;
    return b;
  }
  auto alpha_bar = [](double u) {
    double v = std::cos((u + 0.008) / 1.008 * M_PI / 2);
    return v * v;
  };
  std::vector<float> betas(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i)
    betas[size_t(i)] = float(std::min(1 - alpha_bar(double(i + 1) / n) / alpha_bar(double(i) / n), 0.999));
  return betas;
}

}  // namespace

Ddim::Ddim(const DiffusionConfig& c) : step_ratio_(c.train_steps / c.inference_steps), eta_(c.eta) {
  // cumprod(1 - betas) with a double accumulator, each value rounded to float32 (as LibTorch).
  double product = 1.0;
  for (float beta : make_betas(c)) {
    product *= double(1.0f - beta);
    alphas_cumprod_.push_back(float(product));
  }
  for (int64_t i = c.inference_steps - 1; i >= 0; --i) timesteps_.push_back(i * step_ratio_);
}

float Ddim::alphabar(int64_t t) const { return alphas_cumprod_[size_t(std::max<int64_t>(t, 0))]; }

Ddim::Step Ddim::step_at(int64_t t) const {
  const float ab_t = alphabar(t), ab_prev = alphabar(previous_timestep(t)), beta_t = 1.0f - ab_t;
  float noise_std = 0.0f;
  if (eta_ > 0) noise_std = float(eta_) * std::sqrt((1.0f - ab_prev) / beta_t * (1.0f - ab_t / ab_prev));
  return {std::sqrt(ab_t), std::sqrt(beta_t), std::sqrt(ab_prev),
          std::sqrt(std::max(0.0f, 1.0f - ab_prev - noise_std * noise_std)), noise_std};
}

void Ddim::step(const float* z0, int64_t t, float* x, const float* noise, int64_t n) const {
  const Step s = step_at(t);
  for (int64_t i = 0; i < n; ++i) {
    const float eps = (x[i] - s.sqrt_alphabar * z0[i]) / s.sqrt_beta;
    float prev = s.sqrt_alphabar_prev * z0[i] + s.direction * eps;
    if (s.noise_std > 0) prev += s.noise_std * noise[i];
    x[i] = prev;
  }
}

}  // namespace sage::engine
