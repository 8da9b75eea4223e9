#pragma once
// Random engine weights for the backend and worker-pool tests: float32 normal draws, and DiT
// blocks whose modulations stay near the identity (scales near 1) so activations keep their size.
#include <cstdint>
#include <random>
#include <vector>

#include "engine/networks.h"

namespace sage::test {

inline std::vector<float> normal(size_t n, uint32_t seed, float sigma = 1.0f, float mean = 0.0f) {
  std::mt19937 generator(seed);
  std::normal_distribution<float> d(mean, sigma);
  std::vector<float> out(n);
  for (float& v : out) v = d(generator);
  return out;
}

// `layers` blocks of `shape` with `steps` modulations each; their weights live in `storage`.
inline std::vector<engine::DitBlockWeights> random_dit_blocks(const engine::DitShape& shape, int64_t layers,
                                                              int64_t steps,
                                                              std::vector<std::vector<float>>& storage,
                                                              uint32_t seed = 100) {
  const int64_t W = shape.width, H = shape.hidden;
  auto weights = [&](int64_t n, float sigma) {
    return storage.emplace_back(normal(size_t(n), seed++, sigma)).data();
  };
  std::vector<engine::DitBlockWeights> blocks;
  for (int64_t b = 0; b < layers; ++b) {
    engine::DitBlockWeights block{weights(3 * W * W, 0.2f), weights(3 * W, 0.1f), weights(W * W, 0.2f),
                                  weights(W, 0.1f),         weights(H * W, 0.2f), weights(H, 0.1f),
                                  weights(W * H, 0.1f),     weights(W, 0.1f),     {}};
    for (int64_t s = 0; s < steps; ++s) {
      std::vector<float> m = normal(size_t(6 * W), seed++, 0.3f);
      for (int64_t i = 0; i < W; ++i) m[size_t(W + i)] += 1.0f, m[size_t(4 * W + i)] += 1.0f;
      block.modulation.push_back(std::move(m));
    }
    blocks.push_back(std::move(block));
  }
  return blocks;
}

}  // namespace sage::test
