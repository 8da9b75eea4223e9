// The whole model file as the engine (and so libsage) loads it: the npz archive, its
// configuration, then every network built from the weights, each shape checked against the
// configuration before a buffer is sized by it.
#include <unistd.h>

#include <fstream>

#include "engine/model.h"
#include "fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  // The readers take paths: each input goes through one file of this process.
  static const std::string path = "/tmp/fuzz_model_file." + std::to_string(getpid()) + ".sage";
  std::ofstream(path, std::ios::binary | std::ios::trunc)
      .write(reinterpret_cast<const char*>(data), std::streamsize(size));
  return sage::fuzz::refuse_only_with_sage_errors([&] {
    sage::engine::ModelWeights file = sage::engine::read_model_weights(path);
    sage::engine::Model model(file.config(), file.weights, sage::engine::Backend::Generic);
  });
}
