#include "io/model_file.h"

#include <set>

#include "format/model_archive.h"
#include "format/zip.h"
#include "io/npy.h"
#include "sage/error.h"

namespace sage::io {

void save_model_file(const std::string& path, const ModelFile& model, bool half_precision) {
  // The archive is written entry by entry (not through write_npz's map) to keep state-dict order.
  format::ZipWriter zip;
  zip.add("format.npy", serialize_npy_string(format::kModelFormat));
  zip.add("format_version.npy", serialize_npy(at::scalar_tensor(format::kModelFormatVersion, at::kLong)));
  zip.add("config.npy", serialize_npy_string(model.config_json));
  zip.add("meta.npy", serialize_npy_string(model.meta_json));
  std::set<std::string> seen;
  for (const auto& [name, tensor] : model.tensors) {
    std::string where = path + "[" + name + "]";
    if (format::is_model_file_entry(name))
      fail(where, "tensor name clashes with the model file's own entries");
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

ModelFile load_model_file(const std::string& path) {
  format::ModelArchive archive = format::read_model_archive(path);
  ModelFile model;
  model.config_json = std::move(archive.config_json);
  model.meta_json = std::move(archive.meta_json);
  for (auto& [key, array] : archive.arrays) {
    at::Tensor t = npy_tensor(std::move(array), path + "[" + key + "]");
    if (t.scalar_type() == at::kHalf) t = t.to(at::kFloat);
    model.tensors.emplace_back(key, t);
  }
  return model;
}

bool is_model_file(const std::string& path) { return format::is_model_archive(path); }

}  // namespace sage::io
