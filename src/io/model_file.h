#pragma once
// The project's own model file (`.sage`, laid out in format/model_archive.h) with tensors:
// written atomically, read back into a state dict.
#include <ATen/ATen.h>

#include <map>
#include <string>
#include <vector>

#include "format/model_archive.h"

namespace sage::io {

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
