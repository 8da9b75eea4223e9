#pragma once
// The numpy .npy format without tensors: the header (with every size check a reader needs before
// it allocates), string arrays, conversion to float32, and the bytes of a new file. io/npy.h
// builds tensors on it; the inference engine reads model weights through it.
#include <cstdint>
#include <string>
#include <vector>

namespace sage::format {

struct NpyArray {
  std::string descr;     // numpy descr as stored, e.g. "<f4", "<U6", "|b1"
  char kind = 0;         // numpy kind: f (float16/32/64), i, u (1/2/4/8 bytes), b (bool), U, S
  int64_t itemsize = 0;  // bytes per element (4 per character for U)
  bool big_endian = false;
  bool fortran_order = false;  // of an array of rank > 1
  std::vector<int64_t> shape;
  uint64_t count = 0;                // elements
  std::string data;                  // numeric kinds: the elements' bytes as stored
  std::vector<std::string> strings;  // U and S kinds: the items in C order, UTF-8
  bool is_string() const { return kind == 'U' || kind == 'S'; }
};

// Parses one .npy file's bytes; `where` names it in errors. Refuses object arrays, structured
// dtypes, unsupported widths and a data size that does not match the header.
NpyArray parse_npy_array(const std::string& bytes, const std::string& where);

// A float array (f2, f4, f8) as float32 values in C order. Fails, naming `where`, for other kinds.
std::vector<float> npy_float32(const NpyArray& array, const std::string& where);
// A numeric array (float, integer or bool) as float64 values in C order (integers beyond 2^53
// rounded). Fails, naming `where`, for strings.
std::vector<double> npy_float64(const NpyArray& array, const std::string& where);

// The bytes of a C-order little-endian .npy file holding `data` (already in `descr`'s layout).
std::string npy_bytes(const std::string& descr, const std::vector<int64_t>& shape, const std::string& data);
// The bytes of a 0-d unicode ('<U') scalar.
std::string npy_string_bytes(const std::string& value);

// numpy style: "(3,)", "(2, 3)", "()".
std::string npy_shape_text(const std::vector<int64_t>& shape);
// "float32", "int64", "bool", "string (<U6)".
std::string npy_dtype_name(const NpyArray& array);

}  // namespace sage::format
