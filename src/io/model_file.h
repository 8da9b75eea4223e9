#pragma once
// The project's own model file (`.sage`): one npz-format archive holding
//   `format`   : 0-d string "sage-model"
//   `format_version` : 0-d int64 (kModelFormatVersion)
//   `config`   : 0-d string, the model configuration as JSON (the preset, possibly overridden)
//   `meta`     : 0-d string, JSON with free-form provenance (source, training data, license)
//   `<module>.<key>` : every tensor of the state dict (float32, or float16 when stored in half
//                      precision; integer buffers as they are)
// so numpy can read it too. Written atomically.
#include <ATen/ATen.h>

#include <map>
#include <string>
#include <vector>

namespace sage::io {

constexpr int64_t kModelFormatVersion = 1;

struct ModelFile {
  std::string config_json;
  std::string meta_json = "{}";
  std::vector<std::pair<std::string, at::Tensor>> tensors;  // state-dict order
};

// half_precision stores float32 tensors as float16 (they load back as float32).
void save_model_file(const std::string& path, const ModelFile& model, bool half_precision = false);
// Fails clearly on a missing file, a non-model npz, or another format version.
ModelFile load_model_file(const std::string& path);
// True when the file looks like a model file (for `sage inspect`).
bool is_model_file(const std::string& path);

}  // namespace sage::io
