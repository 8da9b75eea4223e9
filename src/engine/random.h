#pragma once
// The engine's normal draws (initial latents, DDIM step noise): xoshiro256** and Box-Muller, the
// same numbers on every platform and compiler for a seed.
#include <cstdint>

namespace sage::engine {

class NormalSource {
 public:
  explicit NormalSource(uint64_t seed);
  // x[i] = sigma * N(0, 1) for i < n.
  void fill(float* x, int64_t n, float sigma);

 private:
  uint64_t next();
  uint64_t state_[4];
  double spare_ = 0;
  bool has_spare_ = false;
};

}  // namespace sage::engine
