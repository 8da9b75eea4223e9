#pragma once
// The noise schedule and DDIM sampler of the latent diffusion models (SAGE.md section 4), as
// the released diffusers DDIMScheduler is configured: clean-sample prediction, no clipping,
// "leading" timesteps (800, 600, 400, 200, 0 for 5 of 1000), ab_0 for the step past t = 0.
#include <torch/torch.h>

#include <vector>

#include "model/config.h"

namespace sage::model {

class DdimScheduler {
 public:
  explicit DdimScheduler(const DiffusionConfig& config);

  // alphabar_t for t in [0, train_steps), float32 on the CPU.
  const torch::Tensor& alphas_cumprod() const { return alphas_cumprod_; }
  // Inference timesteps, descending.
  const std::vector<int64_t>& timesteps() const { return timesteps_; }
  // The timestep the step from `t` lands on (t - train_steps / inference_steps; < 0 past 0).
  int64_t previous_timestep(int64_t t) const;

  // x_t = sqrt(ab_t) z0 + sqrt(1 - ab_t) noise, timesteps (B,) int64 on any device.
  torch::Tensor add_noise(const torch::Tensor& z0, const torch::Tensor& noise,
                          const torch::Tensor& timesteps) const;
  // One DDIM step from x_t given the predicted clean latent; `noise` is used only when
  // eta > 0 (then it must be defined, shaped like x).
  torch::Tensor step(const torch::Tensor& z0_hat, int64_t t, const torch::Tensor& x,
                     const torch::Tensor& noise = {}) const;
  double eta() const { return eta_; }

 private:
  float alphabar(int64_t t) const;
  torch::Tensor alphas_cumprod_;
  std::vector<int64_t> timesteps_;
  int64_t step_ratio_;
  double eta_;
};

}  // namespace sage::model
