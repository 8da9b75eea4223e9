#pragma once
// The engine's DDIM scheduler (engine/ddim.h) on tensors, for training and the modules' forward.
#include <torch/torch.h>

#include <vector>

#include "engine/ddim.h"

namespace sage::model {

class DdimScheduler {
 public:
  explicit DdimScheduler(const engine::DiffusionConfig& config);

  // alphabar_t for t in [0, train_steps), float32 on the CPU.
  const torch::Tensor& alphas_cumprod() const { return alphas_cumprod_; }
  // Inference timesteps, descending.
  const std::vector<int64_t>& timesteps() const { return ddim_.timesteps(); }
  // The timestep the step from `t` lands on (t - train_steps / inference_steps; < 0 past 0).
  int64_t previous_timestep(int64_t t) const { return ddim_.previous_timestep(t); }

  // x_t = sqrt(ab_t) z0 + sqrt(1 - ab_t) noise, timesteps (B,) int64 on any device.
  torch::Tensor add_noise(const torch::Tensor& z0, const torch::Tensor& noise,
                          const torch::Tensor& timesteps) const;
  // One DDIM step from x_t given the predicted clean latent; `noise` is used only when
  // eta > 0 (then it must be defined, shaped like x).
  torch::Tensor step(const torch::Tensor& z0_hat, int64_t t, const torch::Tensor& x,
                     const torch::Tensor& noise = {}) const;
  double eta() const { return ddim_.eta(); }

 private:
  engine::Ddim ddim_;
  torch::Tensor alphas_cumprod_;
};

}  // namespace sage::model
