#include "format/model_archive.h"

#include "core/files.h"
#include "format/zip.h"
#include "sage/error.h"

namespace sage::format {
namespace {

bool has_npy_suffix(const std::string& name) {
  return name.size() > 4 && name.compare(name.size() - 4, 4, ".npy") == 0;
}

std::string string_entry(const ZipReader& zip, const std::string& key, const std::string& path) {
  const std::string where = path + "[" + key + "]";
  NpyArray v = parse_npy_array(zip.read(key + ".npy"), where);
  if (!v.is_string() || v.strings.size() != 1 || !v.shape.empty())
    fail(where,
         "expected a string scalar, got " + npy_dtype_name(v) + " of shape " + npy_shape_text(v.shape));
  return v.strings[0];
}

int64_t integer_scalar(const NpyArray& v, const std::string& where) {
  if ((v.kind != 'i' && v.kind != 'u') || v.count != 1)
    fail(where,
         "expected an integer scalar, got " + npy_dtype_name(v) + " of shape " + npy_shape_text(v.shape));
  unsigned char bytes[8] = {0};
  for (int64_t i = 0; i < v.itemsize; ++i)
    bytes[v.big_endian ? v.itemsize - 1 - i : i] = static_cast<unsigned char>(v.data[size_t(i)]);
  uint64_t u = 0;
  for (int i = 7; i >= 0; --i) u = (u << 8) | bytes[i];
  if (v.kind == 'i' && v.itemsize < 8 && (u >> (v.itemsize * 8 - 1)) & 1)
    u |= ~uint64_t(0) << (v.itemsize * 8);  // sign extension
  return int64_t(u);
}

ModelArchive read(const std::string& path, bool arrays) {
  require_regular_file(path);
  ZipReader zip(path);
  if (!zip.contains("format.npy") || string_entry(zip, "format", path) != kModelFormat)
    fail(path, "not a sage model file (no 'format' entry \"sage-model\")");
  if (!zip.contains("format_version.npy")) fail(path, "model file without a 'format_version' entry");
  const int64_t version = integer_scalar(
      parse_npy_array(zip.read("format_version.npy"), path + "[format_version]"), path + "[format_version]");
  if (version != kModelFormatVersion)
    fail(path,
         "model file " + path + " has format version " + std::to_string(version) + ", this build reads " +
             std::to_string(kModelFormatVersion),
         ErrorKind::ModelVersion);
  ModelArchive model;
  if (!zip.contains("config.npy")) fail(path, "model file without a 'config' entry");
  model.config_json = string_entry(zip, "config", path);
  if (zip.contains("meta.npy")) model.meta_json = string_entry(zip, "meta", path);
  if (!arrays) return model;
  for (const auto& name : zip.names()) {
    if (!has_npy_suffix(name)) fail(path + "[" + name + "]", "unexpected entry (expected <name>.npy)");
    std::string key = name.substr(0, name.size() - 4);
    if (is_model_file_entry(key)) continue;
    const std::string where = path + "[" + key + "]";
    NpyArray value = parse_npy_array(zip.read(name), where);
    if (value.is_string()) fail(where, "expected a tensor, got " + npy_dtype_name(value));
    model.arrays.emplace_back(key, std::move(value));
  }
  return model;
}

ModelArchive read_as_file_error(const std::string& path, bool arrays) {
  try {
    return read(path, arrays);
  } catch (const Error& e) {
    // A damaged model file is a file problem, whatever part of it is damaged.
    if (e.kind() == ErrorKind::BadInput) throw Error(e.what(), ErrorKind::File);
    throw;
  }
}

}  // namespace

bool is_model_file_entry(const std::string& key) {
  return key == "format" || key == "format_version" || key == "config" || key == "meta";
}

ModelArchive read_model_archive(const std::string& path) { return read_as_file_error(path, true); }
ModelArchive read_model_header(const std::string& path) { return read_as_file_error(path, false); }

bool is_model_archive(const std::string& path) {
  try {
    ZipReader zip(path);
    return zip.contains("format.npy") && string_entry(zip, "format", path) == kModelFormat;
  } catch (const Error&) {
    return false;
  }
}

}  // namespace sage::format
