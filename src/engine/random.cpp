#include "engine/random.h"

#include <cmath>

namespace sage::engine {

NormalSource::NormalSource(uint64_t seed) {
  for (uint64_t& s : state_) {  // splitmix64 spreads the seed over the state
    seed += 0x9e3779b97f4a7c15ull;
    uint64_t z = seed;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    s = z ^ (z >> 31);
  }
}

uint64_t NormalSource::next() {
  auto rotl = [](uint64_t x, int k) { return (x << k) | (x >> (64 - k)); };
  const uint64_t result = rotl(state_[1] * 5, 7) * 9, t = state_[1] << 17;
  state_[2] ^= state_[0];
  state_[3] ^= state_[1];
  state_[1] ^= state_[2];
  state_[0] ^= state_[3];
  state_[2] ^= t;
  state_[3] = rotl(state_[3], 45);
  return result;
}

void NormalSource::fill(float* x, int64_t n, float sigma) {
  for (int64_t i = 0; i < n; ++i) {
    if (has_spare_) {
      has_spare_ = false;
      x[i] = float(sigma * spare_);
      continue;
    }
    // Uniforms in (0, 1]: 53 random bits.
    const double u1 = (double(next() >> 11) + 1.0) * 0x1.0p-53, u2 = double(next() >> 11) * 0x1.0p-53;
    const double radius = std::sqrt(-2.0 * std::log(u1)), angle = 2.0 * M_PI * u2;
    spare_ = radius * std::sin(angle);
    has_spare_ = true;
    x[i] = float(sigma * radius * std::cos(angle));
  }
}

}  // namespace sage::engine
