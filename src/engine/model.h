#pragma once
// A SAGE model on the engine: both diffusion models, the decoder and the refiner, built once
// from a model file (or from weights the LibTorch modules export) on one backend. No LibTorch.
//
//   sage::engine::Model model = sage::engine::Model::load("models/sage-small.sage", "auto");
//   model.predict(windows, B, upper, lower, motion, true, nullptr, threads);
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "engine/backend.h"
#include "engine/config.h"
#include "engine/networks.h"
#include "engine/weights.h"

namespace sage::engine {

// Wall seconds spent per stage, accumulated by predict when given (benchmarks).
struct StageSeconds {
  double upper = 0, lower = 0, decoder = 0;
};

// The float weights the engine reads for `config` (state-dict names, shapes), as its networks
// ask for them: a subset of the LibTorch modules' state dict (inference needs no VQ-VAE
// encoder). Builds the networks once on stand-in zeros, so it allocates the model's size.
std::map<std::string, std::vector<int64_t>> expected_weights(const ModelConfig& config);

class Model {
 public:
  Model(const ModelConfig& config, const Weights& weights, Backend backend);
  // The model file's configuration and weights; `backend` as resolve_backend takes it.
  static Model load(const std::string& path, const std::string& backend = "auto");

  const ModelConfig& config() const { return config_; }
  Backend backend() const { return backend_; }

  // windows (B, N, S, 18) joint-major. upper, lower (B, N/2, D): the starting latents in, the
  // sampled ones out (upper first; the lower model is conditioned on it). motion: each window's
  // last decoder frame (B, 132) when `last_only`, else all its frames (B, N, 132), before the
  // refiner. `step_noise` draws DDIM step noise when eta > 0.
  void predict(const float* windows, int64_t batch, float* upper, float* lower, float* motion, bool last_only,
               NormalSource* step_noise, int threads, StageSeconds* seconds = nullptr) const;

  const Diffusion& diffusion_upper() const { return upper_; }
  const Diffusion& diffusion_lower() const { return lower_; }
  const Decoder& decoder() const { return decoder_; }
  const Refiner& refiner() const { return refiner_; }

 private:
  ModelConfig config_;
  Backend backend_;
  Diffusion upper_, lower_;
  Decoder decoder_;
  Refiner refiner_;
};

}  // namespace sage::engine
