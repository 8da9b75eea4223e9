#pragma once
// The inference options `sage infer` and `sage eval` share: one definition of the flags and of
// their mapping onto model::InferenceOptions.
#include <CLI/CLI.hpp>

#include <cstdint>
#include <string>

#include "model/sage_model.h"

namespace sage::cli {

struct InferenceArgs {
  std::string device = "cpu";
  double init_noise_sigma = -1;  // < 0: the model's configuration
  uint64_t seed = 0;
  int64_t steps = 0;  // DDIM steps; 0: the model's
  int64_t batch_size = 1024;
  std::string backend = "auto";  // the engine's, or "libtorch" (the networks' own forward)
  bool no_refiner = false;       // the decoder's frames as they are
  bool refiner = false;          // the refiner even where the model ships it off
  bool no_smoothing = false;     // without the model's output smoothing
  // The locks after inference: on for what users see (sage infer), off in sage eval unless
  // asked (the published protocol); a command sets its default before add_to.
  bool ik = true;         // hands and head on the tracked poses
  bool foot_lock = true;  // planted feet held, no sole under the floor

  // --init-noise-sigma, --device, --seed, --steps, --batch-size, --backend, --no-refiner,
  // --refiner, --no-smoothing, --ik / --no-ik, --foot-lock / --no-foot-lock.
  void add_to(CLI::App* cmd);
  model::InferenceOptions options() const;
  // The backend that runs, for reports: "libtorch" (asked for, or a CUDA device) or the engine
  // backend that `backend` resolves to.
  std::string backend_name() const;
};

}  // namespace sage::cli
