#pragma once
// The noise schedule and DDIM sampler of the latent diffusion models (SAGE.md section 4), as
// the released diffusers DDIMScheduler is configured: clean-sample prediction, no clipping,
// "leading" timesteps (800, 600, 400, 200, 0 for 5 of 1000), ab_0 for the step past t = 0.
// The one implementation: model/ddim_scheduler.h applies it to tensors for training.
#include <cstdint>
#include <vector>

#include "engine/config.h"

namespace sage::engine {

class Ddim {
 public:
  explicit Ddim(const DiffusionConfig& config);

  // alphabar_t for t in [0, train_steps), float32 as diffusers computes them.
  const std::vector<float>& alphas_cumprod() const { return alphas_cumprod_; }
  const std::vector<int64_t>& timesteps() const { return timesteps_; }  // descending
  // The timestep the step from `t` lands on (t - train_steps / inference_steps; < 0 past 0).
  int64_t previous_timestep(int64_t t) const { return t - step_ratio_; }
  double eta() const { return eta_; }

  // One step from x_t: eps = (x - sqrt(ab_t) z0) / sqrt(1 - ab_t),
  // x_prev = sqrt(ab_prev) z0 + direction eps + noise_std noise.
  struct Step {
    float sqrt_alphabar, sqrt_beta, sqrt_alphabar_prev, direction, noise_std;
  };
  Step step_at(int64_t t) const;
  // x (n) <- x_prev given the predicted clean latent z0 (n); `noise` (n) is read only when
  // noise_std > 0 (eta > 0).
  void step(const float* z0, int64_t t, float* x, const float* noise, int64_t n) const;

 private:
  float alphabar(int64_t t) const;  // ab_0 past t = 0, as the released configuration
  std::vector<float> alphas_cumprod_;
  std::vector<int64_t> timesteps_;
  int64_t step_ratio_;
  double eta_;
};

}  // namespace sage::engine
