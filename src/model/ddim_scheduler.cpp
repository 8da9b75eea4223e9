#include "model/ddim_scheduler.h"

namespace sage::model {

DdimScheduler::DdimScheduler(const engine::DiffusionConfig& c)
    : ddim_(c), alphas_cumprod_(torch::tensor(ddim_.alphas_cumprod(), torch::kFloat)) {}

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
  const engine::Ddim::Step s = ddim_.step_at(t);
  torch::Tensor eps = (x - s.sqrt_alphabar * z0_hat) / s.sqrt_beta;
  torch::Tensor prev = s.sqrt_alphabar_prev * z0_hat + s.direction * eps;
  if (s.noise_std > 0) {
    TORCH_CHECK(noise.defined(), "DDIM step with eta > 0 needs noise");
    prev = prev + s.noise_std * noise;
  }
  return prev;
}

}  // namespace sage::model
