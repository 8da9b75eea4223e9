#include "io/model_file.h"

#include <set>

#include "core/files.h"
#include "io/npy.h"
#include "io/zip.h"
#include "sage/error.h"

namespace sage::io {

namespace {

constexpr const char* kFormat = "sage-model";
const std::set<std::string> kReservedKeys = {"format", "format_version", "config", "meta"};

bool has_npy_suffix(const std::string& name) {
  return name.size() > 4 && name.compare(name.size() - 4, 4, ".npy") == 0;
}

std::string string_entry(const ZipReader& zip, const std::string& key, const std::string& path) {
  NpyValue v = parse_npy(zip.read(key + ".npy"), path + "[" + key + "]");
  if (!v.is_string() || v.strings.size() != 1)
    fail(path + "[" + key + "]", "expected a string scalar, got " + npy_describe(v));
  return v.strings[0];
}

}  // namespace

void save_model_file(const std::string& path, const ModelFile& model, bool half_precision) {
  // The archive is written entry by entry (not through write_npz's map) to keep state-dict order.
  ZipWriter zip;
  zip.add("format.npy", serialize_npy_string(kFormat));
  zip.add("format_version.npy", serialize_npy(at::scalar_tensor(kModelFormatVersion, at::kLong)));
  zip.add("config.npy", serialize_npy_string(model.config_json));
  zip.add("meta.npy", serialize_npy_string(model.meta_json));
  std::set<std::string> seen;
  for (const auto& [name, tensor] : model.tensors) {
    std::string where = path + "[" + name + "]";
    if (kReservedKeys.count(name)) fail(where, "tensor name clashes with the model file's own entries");
    if (!seen.insert(name).second) fail(where, "tensor name given twice");
    at::Tensor stored = tensor.detach().to(at::kCPU);
    if (half_precision && stored.scalar_type() == at::kFloat) {
      stored = stored.to(at::kHalf);
      // float16 tops out at 65504: refuse to turn finite weights into infinities silently.
      if (stored.isinf().any().item<bool>() && !tensor.isinf().any().item<bool>())
        fail(where, "values exceed the float16 range; save it in full precision");
    }
    zip.add(name + ".npy", serialize_npy(stored));
  }
  zip.write(path);
}

namespace {

ModelFile read_model_file(const std::string& path) {
  require_regular_file(path);
  ZipReader zip(path);
  if (!zip.contains("format.npy") || string_entry(zip, "format", path) != kFormat)
    fail(path, "not a sage model file (no 'format' entry \"sage-model\")");
  NpyValue version = parse_npy(zip.read("format_version.npy"), path + "[format_version]");
  if (version.is_string() || version.tensor.numel() != 1 || at::isFloatingType(version.tensor.scalar_type()))
    fail(path + "[format_version]", "expected an integer scalar, got " + npy_describe(version));
  int64_t v = version.tensor.item<int64_t>();
  if (v != kModelFormatVersion)
    fail(path, "model file " + path + " has format version " + std::to_string(v) + ", this build reads " +
                   std::to_string(kModelFormatVersion),
         ErrorKind::ModelVersion);
  ModelFile model;
  if (!zip.contains("config.npy")) fail(path, "model file without a 'config' entry");
  model.config_json = string_entry(zip, "config", path);
  if (zip.contains("meta.npy")) model.meta_json = string_entry(zip, "meta", path);
  for (const auto& name : zip.names()) {
    if (!has_npy_suffix(name)) fail(path + "[" + name + "]", "unexpected entry (expected <name>.npy)");
    std::string key = name.substr(0, name.size() - 4);
    if (kReservedKeys.count(key)) continue;
    NpyValue value = parse_npy(zip.read(name), path + "[" + key + "]");
    if (value.is_string()) fail(path + "[" + key + "]", "expected a tensor, got " + npy_describe(value));
    at::Tensor t = value.tensor;
    if (t.scalar_type() == at::kHalf) t = t.to(at::kFloat);
    model.tensors.emplace_back(key, t);
  }
  return model;
}

}  // namespace

ModelFile load_model_file(const std::string& path) {
  try {
    return read_model_file(path);
  } catch (const Error& e) {
    // A damaged model file is a file problem, whatever part of it is damaged.
    if (e.kind() == ErrorKind::BadInput) throw Error(e.what(), ErrorKind::File);
    throw;
  }
}

bool is_model_file(const std::string& path) {
  try {
    ZipReader zip(path);
    return zip.contains("format.npy") && string_entry(zip, "format", path) == kFormat;
  } catch (const Error&) {
    return false;
  }
}

}  // namespace sage::io
