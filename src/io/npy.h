#pragma once
// numpy .npy and .npz, read and write. Numeric arrays become tensors of the matching dtype
// (float16/32/64, int8..int64, uint8, bool; others widened: uint16->int32, uint32/uint64->int64);
// 0-d unicode ('<U') and byte-string ('|S') scalars and 1-d arrays of them become strings.
// Big-endian data is byte-swapped; Fortran order is handled on read.
#include <ATen/ATen.h>

#include "format/npy_format.h"

#include <map>
#include <string>
#include <vector>

namespace sage::io {

struct NpyValue {
  at::Tensor tensor;                 // defined for numeric and bool arrays
  std::vector<std::string> strings;  // for string arrays (row-major), one item for a 0-d scalar
  std::vector<int64_t> shape;        // numpy shape (also for strings)
  std::string dtype;                 // numpy descr as stored, e.g. "<f4", "<U6", "|b1"
  bool is_string() const { return !tensor.defined(); }
};

using NpzArchive = std::map<std::string, NpyValue>;

NpyValue parse_npy(const std::string& bytes, const std::string& where);
// A parsed numeric array (format/npy_format.h) as a tensor of the matching dtype.
at::Tensor npy_tensor(format::NpyArray array, const std::string& where);
NpyValue read_npy(const std::string& path);
NpzArchive read_npz(const std::string& path);
// Only the named keys (those present; the others are left out and never parsed), so a file with
// unsupported extra arrays (e.g. pickled objects) still yields the arrays a reader needs.
NpzArchive read_npz(const std::string& path, const std::vector<std::string>& keys);

std::string serialize_npy(const at::Tensor& tensor);                // C order, little-endian, native dtype
std::string serialize_npy_string(const std::string& value);         // 0-d '<U' scalar
void write_npy(const std::string& path, const at::Tensor& tensor);  // atomic
// Writes an npz atomically; `deflate` chooses np.savez_compressed-style entries.
void write_npz(const std::string& path, const std::map<std::string, at::Tensor>& arrays,
               const std::map<std::string, std::string>& strings = {}, bool deflate = false);

// Typed access with clear errors: "<file>[<key>]: expected float array of shape (T,156), got ..."
const NpyValue& npz_get(const NpzArchive& npz, const std::string& key, const std::string& where);
bool npz_has(const NpzArchive& npz, const std::string& key);
// A numeric array as float64, its shape checked against `shape` (-1 = any size in that axis).
at::Tensor npz_float_array(const NpzArchive& npz, const std::string& key, const std::string& where,
                           const std::vector<int64_t>& shape);
// A 0-d (or one-element) string.
std::string npz_string(const NpzArchive& npz, const std::string& key, const std::string& where);

// For messages and summaries: "float64 array of shape (601, 156)", "string (<U6) scalar".
std::string npy_describe(const NpyValue& value);

}  // namespace sage::io
