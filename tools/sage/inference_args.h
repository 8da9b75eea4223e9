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
  int64_t batch_size = 1024;
  bool plain = false;  // the networks' own forward instead of the fast path
  bool fp32 = false;   // the fast path without bf16 products
  bool no_refiner = false;  // the decoder's frames as they are
  bool refiner = false;     // the refiner even where the model ships it off

  // --init-noise-sigma, --device, --seed, --batch-size, --plain, --fp32, --no-refiner.
  void add_to(CLI::App* cmd);
  model::InferenceOptions options() const;
  // "plain", "fast fp32" or "fast bf16", for reports.
  std::string path_name() const { return plain ? "plain" : fp32 ? "fast fp32" : "fast bf16"; }
};

}  // namespace sage::cli
