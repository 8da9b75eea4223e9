#include "io/npy.h"

#include <algorithm>
#include <cstring>
#include <limits>
#include <numeric>

#include "core/files.h"
#include "format/npy_format.h"
#include "format/zip.h"
#include "sage/error.h"

namespace sage::io {

namespace {

// The tensor type a stored numpy type becomes (unsigned types beyond uint8 widened: torch has
// no uint16..uint64).
at::ScalarType scalar_of(const format::NpyArray& a) {
  switch (a.kind) {
    case 'f': return a.itemsize == 2 ? at::kHalf : a.itemsize == 4 ? at::kFloat : at::kDouble;
    case 'i':
      return a.itemsize == 1   ? at::kChar
             : a.itemsize == 2 ? at::kShort
             : a.itemsize == 4 ? at::kInt
                               : at::kLong;
    case 'u': return a.itemsize == 1 ? at::kByte : a.itemsize == 2 ? at::kInt : at::kLong;
    default: return at::kBool;
  }
}

std::string descr_of(at::ScalarType type) {
  switch (type) {
    case at::kHalf: return "<f2";
    case at::kFloat: return "<f4";
    case at::kDouble: return "<f8";
    case at::kChar: return "|i1";
    case at::kShort: return "<i2";
    case at::kInt: return "<i4";
    case at::kLong: return "<i8";
    case at::kByte: return "|u1";
    case at::kBool: return "|b1";
    default:
      throw Error(std::string("cannot write tensors of type ") + at::toString(type) +
                  " to npy (supported: float16/32/64, int8..int64, uint8, bool)");
  }
}

const char* dtype_name(at::ScalarType t) {
  switch (t) {
    case at::kHalf: return "float16";
    case at::kFloat: return "float32";
    case at::kDouble: return "float64";
    case at::kChar: return "int8";
    case at::kShort: return "int16";
    case at::kInt: return "int32";
    case at::kLong: return "int64";
    case at::kByte: return "uint8";
    case at::kBool: return "bool";
    default: return "other";
  }
}

}  // namespace

NpyValue parse_npy(const std::string& bytes, const std::string& where) {
  format::NpyArray a = format::parse_npy_array(bytes, where);
  NpyValue out;
  out.dtype = a.descr;
  out.shape = a.shape;
  if (a.is_string()) {
    out.strings = std::move(a.strings);
  } else {
    out.tensor = npy_tensor(std::move(a), where);
  }
  return out;
}

at::Tensor npy_tensor(format::NpyArray a, const std::string& where) {
  {  // this reader copies little-endian bytes straight into tensors
    const uint16_t probe = 1;
    if (*reinterpret_cast<const unsigned char*>(&probe) != 1)
      fail(where, "big-endian hosts are not supported");
  }
  if (a.is_string()) fail(where, "expected a numeric array, got " + format::npy_dtype_name(a));
  std::vector<int64_t> shape = a.shape;
  // The stored elements as they are (native width), then unsigned types widened.
  at::ScalarType stored = scalar_of(a);
  if (a.kind == 'u' && a.itemsize == 2) stored = at::kShort;
  if (a.kind == 'u' && a.itemsize == 4) stored = at::kInt;
  std::vector<int64_t> file_shape = shape;
  if (a.fortran_order) std::reverse(file_shape.begin(), file_shape.end());
  at::Tensor t = at::empty(file_shape, at::TensorOptions().dtype(stored));
  if (!a.data.empty()) std::memcpy(t.data_ptr(), a.data.data(), a.data.size());
  if (a.big_endian && a.itemsize > 1) {
    auto* p = static_cast<char*>(t.data_ptr());
    for (uint64_t i = 0; i < a.count; ++i) std::reverse(p + i * a.itemsize, p + (i + 1) * a.itemsize);
  }
  if (a.kind == 'b') {  // torch requires bools to be 0 or 1
    auto* p = static_cast<uint8_t*>(t.data_ptr());
    for (uint64_t i = 0; i < a.count; ++i) p[i] = p[i] != 0;
  }
  if (a.kind == 'u' && a.itemsize == 2) t = t.to(at::kInt).bitwise_and(0xffff);
  if (a.kind == 'u' && a.itemsize == 4) t = t.to(at::kLong).bitwise_and(int64_t(0xffffffff));
  if (a.kind == 'u' && a.itemsize == 8 && a.count > 0 && t.lt(0).any().item<bool>())
    fail(where, "uint64 values above 2^63-1 cannot be represented (torch has no uint64)");
  if (a.fortran_order) {
    std::vector<int64_t> dims(shape.size());
    std::iota(dims.rbegin(), dims.rend(), 0);
    t = t.permute(dims).contiguous();
  }
  return t;
}

NpyValue read_npy(const std::string& path) { return parse_npy(read_file(path), path); }

namespace {
// numpy's key for an archive member: the name without its ".npy".
std::string npz_key(const std::string& name) {
  if (name.size() > 4 && name.compare(name.size() - 4, 4, ".npy") == 0)
    return name.substr(0, name.size() - 4);
  return name;
}
}  // namespace

NpzArchive read_npz(const std::string& path) {
  format::ZipReader zip(path);
  NpzArchive out;
  for (const auto& name : zip.names())
    out[npz_key(name)] = parse_npy(zip.read(name), path + "[" + npz_key(name) + "]");
  return out;
}

NpzArchive read_npz(const std::string& path, const std::vector<std::string>& keys) {
  format::ZipReader zip(path);
  NpzArchive out;
  for (const auto& name : zip.names()) {
    std::string key = npz_key(name);
    if (std::find(keys.begin(), keys.end(), key) != keys.end())
      out[key] = parse_npy(zip.read(name), path + "[" + key + "]");
  }
  return out;
}

std::string serialize_npy(const at::Tensor& tensor) {
  at::Tensor t = tensor.detach().to(at::kCPU).contiguous();
  std::string descr = descr_of(t.scalar_type());
  std::string data(static_cast<const char*>(t.data_ptr()), t.numel() * t.element_size());
  return format::npy_bytes(descr, t.sizes().vec(), data);
}

std::string serialize_npy_string(const std::string& value) { return format::npy_string_bytes(value); }

namespace {

// The writers' outputs are motion and data, where NaN or Inf only ever means a failed
// computation: such an array is refused (as the BVH writer does), not written for a reader to
// trip over. Model files keep whatever their weights are (model_file.cpp).
std::string finite_npy(const at::Tensor& tensor) {
  if (at::isFloatingType(tensor.scalar_type()) && tensor.numel() > 0 &&
      !at::isfinite(tensor).all().item<bool>())
    fail("array of shape " + c10::str(tensor.sizes()), "holds NaN or infinite values; nothing written");
  return serialize_npy(tensor);
}

}  // namespace

void write_npy(const std::string& path, const at::Tensor& tensor) {
  std::string bytes;
  try {
    bytes = finite_npy(tensor);
  } catch (const Error& e) {
    fail(path, e.what());
  }
  write_file_atomic(path, bytes);
}

void write_npz(const std::string& path, const std::map<std::string, at::Tensor>& arrays,
               const std::map<std::string, std::string>& strings, bool deflate) {
  format::ZipWriter zip;
  for (const auto& [key, tensor] : arrays) {
    try {
      zip.add(key + ".npy", finite_npy(tensor), deflate);
    } catch (const Error& e) {
      fail(path + "[" + key + "]", e.what());
    }
  }
  for (const auto& [key, value] : strings) {
    if (arrays.count(key)) fail(path + "[" + key + "]", "key given both as an array and as a string");
    try {
      zip.add(key + ".npy", serialize_npy_string(value), deflate);
    } catch (const Error& e) {
      fail(path + "[" + key + "]", e.what());
    }
  }
  zip.write(path);
}

bool npz_has(const NpzArchive& npz, const std::string& key) { return npz.count(key) > 0; }

const NpyValue& npz_get(const NpzArchive& npz, const std::string& key, const std::string& where) {
  auto it = npz.find(key);
  if (it == npz.end()) {
    std::string keys;
    for (const auto& [k, v] : npz) keys += (keys.empty() ? "" : ", ") + k;
    fail(where + "[" + key + "]", "missing key (the file has: " + (keys.empty() ? "nothing" : keys) + ")");
  }
  return it->second;
}

std::string npy_describe(const NpyValue& value) {
  std::string kind =
      value.is_string() ? "string (" + value.dtype + ")" : dtype_name(value.tensor.scalar_type());
  return kind + (value.shape.empty() ? " scalar" : " array of shape " + format::npy_shape_text(value.shape));
}

at::Tensor npz_float_array(const NpzArchive& npz, const std::string& key, const std::string& where,
                           const std::vector<int64_t>& shape) {
  const NpyValue& v = npz_get(npz, key, where);
  bool shape_ok = v.shape.size() == shape.size();
  for (size_t i = 0; shape_ok && i < shape.size(); ++i) shape_ok = shape[i] < 0 || shape[i] == v.shape[i];
  if (v.is_string() || v.tensor.scalar_type() == at::kBool || !shape_ok) {
    std::string expected = "(";
    for (size_t i = 0; i < shape.size(); ++i)
      expected += (i ? ", " : "") + (shape[i] < 0 ? std::string("*") : std::to_string(shape[i]));
    expected += shape.size() == 1 ? ",)" : ")";
    fail(where + "[" + key + "]",
         "expected a numeric array of shape " + expected + ", got " + npy_describe(v));
  }
  return v.tensor.to(at::kDouble);
}

std::string npz_string(const NpzArchive& npz, const std::string& key, const std::string& where) {
  const NpyValue& v = npz_get(npz, key, where);
  if (!v.is_string() || v.strings.size() != 1)
    fail(where + "[" + key + "]", "expected a string scalar, got " + npy_describe(v));
  return v.strings[0];
}

}  // namespace sage::io
