#include "engine/model.h"

#include <chrono>

namespace sage::engine {

Model::Model(const ModelConfig& config, const Weights& weights, Backend backend)
    : config_(config),
      backend_(backend),
      upper_(weights, "diffusion_upper.", config, /*lower=*/false, backend),
      lower_(weights, "diffusion_lower.", config, /*lower=*/true, backend),
      decoder_(weights, "decoder.", config, backend),
      refiner_(weights, "refiner.", config, backend) {}

std::map<std::string, std::vector<int64_t>> expected_weights(const ModelConfig& config) {
  Weights stand_in = Weights::stand_in();
  Model(config, stand_in, Backend::Generic);
  std::map<std::string, std::vector<int64_t>> out;
  for (const auto& [name, array] : stand_in.arrays()) out.emplace(name, array.shape);
  return out;
}

Model Model::load(const std::string& path, const std::string& backend) {
  ModelWeights file = read_model_weights(path);
  return Model(file.config(), file.weights, resolve_backend(backend, "backend"));
}

void Model::predict(const float* windows, int64_t batch, float* upper, float* lower, float* motion,
                    bool last_only, NormalSource* step_noise, int threads, StageSeconds* seconds) const {
  auto clock = std::chrono::steady_clock::now();
  auto lap = [&](double StageSeconds::*stage) {
    if (!seconds) return;
    const auto now = std::chrono::steady_clock::now();
    seconds->*stage += std::chrono::duration<double>(now - clock).count();
    clock = now;
  };
  upper_.sample(windows, batch, nullptr, upper, step_noise, threads);
  lap(&StageSeconds::upper);
  lower_.sample(windows, batch, upper, lower, step_noise, threads);
  lap(&StageSeconds::lower);
  decoder_.forward(upper, lower, windows, batch, last_only, motion, threads);
  lap(&StageSeconds::decoder);
}

}  // namespace sage::engine
