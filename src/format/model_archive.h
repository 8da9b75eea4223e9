#pragma once
// The project's model file (`.sage`) as stored, without tensors: one npz-format archive holding
//   `format`          0-d string "sage-model"
//   `format_version`  0-d int64 (kModelFormatVersion)
//   `config`          0-d string, the model configuration as JSON (the preset, possibly overridden)
//   `meta`            0-d string, JSON with free-form provenance (source, training data, license)
//   `<module>.<key>`  every tensor of the state dict (float32, or float16 when stored in half
//                     precision; integer buffers as they are)
// so numpy can read it too. io/model_file.h writes it and reads it into tensors; the engine
// reads its float arrays directly.
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "format/npy_format.h"

namespace sage::format {

constexpr int64_t kModelFormatVersion = 1;
constexpr const char* kModelFormat = "sage-model";
// The entries that are not state-dict tensors.
bool is_model_file_entry(const std::string& key);

struct ModelArchive {
  std::string config_json;
  std::string meta_json = "{}";
  std::vector<std::pair<std::string, NpyArray>> arrays;  // state-dict order, numeric only
};

// Fails (sage::Error of kind File, or ModelVersion for another format version) on a missing
// file, a non-model archive, or a damaged entry; messages name the file and the entry.
ModelArchive read_model_archive(const std::string& path);
// The same checks and errors, but only the configuration and meta: no array is read (for
// callers that need the model's body or provenance, not its weights).
ModelArchive read_model_header(const std::string& path);
// True when the file looks like a model file (for `sage inspect`).
bool is_model_archive(const std::string& path);

}  // namespace sage::format
