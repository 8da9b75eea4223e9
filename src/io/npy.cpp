#include "io/npy.h"

#include <algorithm>
#include <cstring>
#include <limits>
#include <numeric>

#include "core/files.h"
#include "io/zip.h"
#include "sage/error.h"

namespace sage::io {

namespace {

const char kMagic[] = "\x93NUMPY";
constexpr size_t kMagicSize = 6;
constexpr int kMaxHeaderDepth = 16;  // nesting limit: a malicious "((((..." must not overflow the stack

// --- The header: a Python dict literal such as
//     {'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }
struct PyLiteral {
  enum Kind { kString, kBool, kInt, kNone, kSequence, kDict } kind = kNone;
  std::string text;  // kString
  bool flag = false;  // kBool
  int64_t number = 0;  // kInt
  std::vector<PyLiteral> items;  // kSequence (tuple or list)
  bool is_list = false;
  std::vector<std::pair<std::string, PyLiteral>> entries;  // kDict
};

class HeaderParser {
 public:
  HeaderParser(const std::string& text, const std::string& where) : s_(text), where_(where) {}

  PyLiteral parse_all() {
    PyLiteral v = value(0);
    skip_space();
    if (pos_ != s_.size()) bad("unexpected text after the dict");
    return v;
  }

 private:
  [[noreturn]] void bad(const std::string& why) const {
    std::string shown = s_.size() > 120 ? s_.substr(0, 120) + "..." : s_;
    for (auto& c : shown)
      if (static_cast<unsigned char>(c) < 32) c = ' ';
    fail(where_, "bad npy header dict (" + why + "): " + shown);
  }
  void skip_space() {
    while (pos_ < s_.size() && (s_[pos_] == ' ' || s_[pos_] == '\t' || s_[pos_] == '\n' || s_[pos_] == '\r'))
      ++pos_;
  }
  bool eat(char c) {
    skip_space();
    if (pos_ < s_.size() && s_[pos_] == c) {
      ++pos_;
      return true;
    }
    return false;
  }
  bool eat_word(const char* word) {
    size_t n = std::strlen(word);
    if (s_.compare(pos_, n, word) == 0) {
      pos_ += n;
      return true;
    }
    return false;
  }

  PyLiteral value(int depth) {
    if (depth > kMaxHeaderDepth) bad("nested too deeply");
    skip_space();
    if (pos_ >= s_.size()) bad("unexpected end");
    PyLiteral v;
    char c = s_[pos_];
    if (c == '\'' || c == '"') {
      v.kind = PyLiteral::kString;
      v.text = string_literal();
    } else if (c == '{') {
      ++pos_;
      v.kind = PyLiteral::kDict;
      while (!eat('}')) {
        skip_space();
        if (pos_ >= s_.size() || (s_[pos_] != '\'' && s_[pos_] != '"')) bad("expected a string key");
        std::string key = string_literal();
        if (!eat(':')) bad("expected ':' after key '" + key + "'");
        v.entries.emplace_back(key, value(depth + 1));
        if (!eat(',')) {
          if (!eat('}')) bad("expected ',' or '}'");
          break;
        }
      }
    } else if (c == '(' || c == '[') {
      char close = c == '(' ? ')' : ']';
      ++pos_;
      v.kind = PyLiteral::kSequence;
      v.is_list = c == '[';
      while (!eat(close)) {
        v.items.push_back(value(depth + 1));
        if (!eat(',')) {
          if (!eat(close)) bad(std::string("expected ',' or '") + close + "'");
          break;
        }
      }
    } else if (eat_word("True")) {
      v.kind = PyLiteral::kBool;
      v.flag = true;
    } else if (eat_word("False")) {
      v.kind = PyLiteral::kBool;
    } else if (eat_word("None")) {
      v.kind = PyLiteral::kNone;
    } else if (c == '-' || (c >= '0' && c <= '9')) {
      v.kind = PyLiteral::kInt;
      bool negative = c == '-';
      if (negative) ++pos_;
      if (pos_ >= s_.size() || s_[pos_] < '0' || s_[pos_] > '9') bad("bad number");
      uint64_t n = 0;
      while (pos_ < s_.size() && s_[pos_] >= '0' && s_[pos_] <= '9') {
        n = n * 10 + uint64_t(s_[pos_++] - '0');
        if (n > uint64_t(std::numeric_limits<int64_t>::max())) bad("number too large");
      }
      if (pos_ < s_.size() && s_[pos_] == 'L') ++pos_;  // Python 2 long literals
      v.number = negative ? -int64_t(n) : int64_t(n);
    } else {
      bad(std::string("unexpected character '") + c + "'");
    }
    return v;
  }

  std::string string_literal() {
    char quote = s_[pos_++];
    std::string out;
    while (true) {
      if (pos_ >= s_.size()) bad("unterminated string");
      char c = s_[pos_++];
      if (c == quote) break;
      if (c == '\\') {
        if (pos_ >= s_.size()) bad("unterminated string");
        c = s_[pos_++];
      }
      out.push_back(c);
    }
    return out;
  }

  const std::string& s_;
  const std::string& where_;
  size_t pos_ = 0;
};

// --- dtypes
struct DtypeInfo {
  char kind = 0;       // numpy kind: f i u b U S
  int64_t itemsize = 0;  // bytes per element
  bool big_endian = false;
  at::ScalarType scalar = at::kFloat;  // the tensor type we produce (numeric kinds)
};

DtypeInfo parse_descr(const std::string& descr, const std::string& where) {
  if (descr.size() < 2) fail(where, "bad npy dtype '" + descr + "'");
  DtypeInfo d;
  size_t at = 0;
  if (descr[0] == '<' || descr[0] == '>' || descr[0] == '|' || descr[0] == '=') {
    d.big_endian = descr[0] == '>';
    at = 1;
  }
  d.kind = descr[at];
  std::string size_text = descr.substr(at + 1);
  if (d.kind == 'O') fail(where, "object arrays (pickled) are not supported");
  bool digits = !size_text.empty() && size_text.size() <= 9 &&
                std::all_of(size_text.begin(), size_text.end(), [](char c) { return c >= '0' && c <= '9'; });
  auto unsupported = [&]() {
    fail(where, "unsupported dtype '" + descr +
                    "' (supported: float16/32/64, int8..int64, uint8..uint64, bool, unicode and "
                    "byte strings)");
  };
  if (!digits) unsupported();
  d.itemsize = std::stoll(size_text);
  switch (d.kind) {
    case 'f':
      if (d.itemsize == 2) d.scalar = at::kHalf;
      else if (d.itemsize == 4) d.scalar = at::kFloat;
      else if (d.itemsize == 8) d.scalar = at::kDouble;
      else unsupported();
      break;
    case 'i':
      if (d.itemsize == 1) d.scalar = at::kChar;
      else if (d.itemsize == 2) d.scalar = at::kShort;
      else if (d.itemsize == 4) d.scalar = at::kInt;
      else if (d.itemsize == 8) d.scalar = at::kLong;
      else unsupported();
      break;
    case 'u':  // torch has no unsigned types beyond uint8: widen
      if (d.itemsize == 1) d.scalar = at::kByte;
      else if (d.itemsize == 2) d.scalar = at::kInt;
      else if (d.itemsize == 4 || d.itemsize == 8) d.scalar = at::kLong;
      else unsupported();
      break;
    case 'b':
      if (d.itemsize != 1) unsupported();
      d.scalar = at::kBool;
      break;
    case 'U':
      d.itemsize *= 4;  // UCS-4 characters
      break;
    case 'S':
      break;
    default:
      unsupported();
  }
  return d;
}

std::string shape_text(const std::vector<int64_t>& shape) {
  std::string s = "(";
  for (size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  if (shape.size() == 1) s += ",";
  return s + ")";
}

void append_utf8(std::string& out, uint32_t cp, const std::string& where) {
  if (cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))
    fail(where, "invalid unicode code point " + std::to_string(cp) + " in a string array");
  if (cp < 0x80) {
    out.push_back(char(cp));
  } else if (cp < 0x800) {
    out.push_back(char(0xC0 | (cp >> 6)));
    out.push_back(char(0x80 | (cp & 0x3F)));
  } else if (cp < 0x10000) {
    out.push_back(char(0xE0 | (cp >> 12)));
    out.push_back(char(0x80 | ((cp >> 6) & 0x3F)));
    out.push_back(char(0x80 | (cp & 0x3F)));
  } else {
    out.push_back(char(0xF0 | (cp >> 18)));
    out.push_back(char(0x80 | ((cp >> 12) & 0x3F)));
    out.push_back(char(0x80 | ((cp >> 6) & 0x3F)));
    out.push_back(char(0x80 | (cp & 0x3F)));
  }
}

std::vector<uint32_t> utf8_code_points(const std::string& s) {
  std::vector<uint32_t> out;
  for (size_t i = 0; i < s.size();) {
    unsigned char c = static_cast<unsigned char>(s[i]);
    int extra = c < 0x80 ? 0 : (c >> 5) == 6 ? 1 : (c >> 4) == 14 ? 2 : (c >> 3) == 30 ? 3 : -1;
    if (extra < 0 || i + extra >= s.size())
      throw Error("string is not valid UTF-8");
    uint32_t cp = extra == 0 ? c : c & (0x3F >> extra);
    for (int k = 1; k <= extra; ++k) {
      unsigned char cc = static_cast<unsigned char>(s[i + k]);
      if ((cc >> 6) != 2) throw Error("string is not valid UTF-8");
      cp = (cp << 6) | (cc & 0x3F);
    }
    out.push_back(cp);
    i += extra + 1;
  }
  return out;
}

// Position in the file of the element at C-order position `c_index` of a Fortran-order array.
int64_t fortran_offset(int64_t c_index, const std::vector<int64_t>& shape) {
  int64_t offset = 0, stride = 1;
  std::vector<int64_t> idx(shape.size());
  for (size_t d = shape.size(); d-- > 0;) {
    idx[d] = c_index % shape[d];
    c_index /= shape[d];
  }
  for (size_t d = 0; d < shape.size(); ++d) {
    offset += idx[d] * stride;
    stride *= shape[d];
  }
  return offset;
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

std::string npy_bytes(const std::string& descr, const std::vector<int64_t>& shape, const std::string& data) {
  std::string header = "{'descr': '" + descr + "', 'fortran_order': False, 'shape': " + shape_text(shape) + ", }";
  // numpy pads the header with spaces to a multiple of 64 bytes and ends it with a newline.
  size_t prefix = kMagicSize + 2 + 2;  // magic, version, 16-bit length (version 1.0)
  bool v2 = header.size() + 1 + prefix + 64 > 0xffff;
  if (v2) prefix += 2;
  size_t total = prefix + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header.push_back('\n');
  std::string out(kMagic, kMagicSize);
  out.push_back(char(v2 ? 2 : 1));
  out.push_back(0);
  uint64_t len = header.size();
  for (int i = 0; i < (v2 ? 4 : 2); ++i) out.push_back(char((len >> (8 * i)) & 0xff));
  out += header;
  out += data;
  return out;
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
  static_assert(sizeof(uint32_t) == 4, "");
  {  // this reader copies little-endian bytes straight into tensors
    const uint16_t probe = 1;
    if (*reinterpret_cast<const unsigned char*>(&probe) != 1) fail(where, "big-endian hosts are not supported");
  }
  if (bytes.size() < kMagicSize + 2 || bytes.compare(0, kMagicSize, kMagic, kMagicSize) != 0)
    fail(where, "bad magic: not an npy file");
  int major = static_cast<unsigned char>(bytes[6]), minor = static_cast<unsigned char>(bytes[7]);
  if (major < 1 || major > 3 || minor != 0)
    fail(where, "unsupported npy format version " + std::to_string(major) + "." + std::to_string(minor) +
                    " (supported: 1.0, 2.0, 3.0)");
  size_t len_bytes = major == 1 ? 2 : 4;
  if (bytes.size() < kMagicSize + 2 + len_bytes) fail(where, "truncated npy header");
  uint64_t header_len = 0;
  for (size_t i = len_bytes; i-- > 0;)
    header_len = (header_len << 8) | static_cast<unsigned char>(bytes[kMagicSize + 2 + i]);
  size_t header_start = kMagicSize + 2 + len_bytes;
  if (header_len > bytes.size() - header_start) fail(where, "truncated npy header");
  std::string header_text = bytes.substr(header_start, header_len);

  PyLiteral header = HeaderParser(header_text, where).parse_all();
  if (header.kind != PyLiteral::kDict) fail(where, "bad npy header dict: not a dict");
  const PyLiteral *descr = nullptr, *fortran = nullptr, *shape = nullptr;
  for (const auto& [key, value] : header.entries) {
    if (key == "descr") descr = &value;
    else if (key == "fortran_order") fortran = &value;
    else if (key == "shape") shape = &value;
  }
  if (!descr || !fortran || !shape)
    fail(where, "bad npy header dict: needs 'descr', 'fortran_order' and 'shape'");
  if (descr->kind == PyLiteral::kSequence) fail(where, "structured dtypes (record arrays) are not supported");
  if (descr->kind != PyLiteral::kString) fail(where, "bad npy header dict: 'descr' is not a string");
  if (fortran->kind != PyLiteral::kBool) fail(where, "bad npy header dict: 'fortran_order' is not True/False");
  if (shape->kind != PyLiteral::kSequence || shape->is_list)
    fail(where, "bad npy header dict: 'shape' is not a tuple");

  NpyValue out;
  out.dtype = descr->text;
  for (const auto& dim : shape->items) {
    if (dim.kind != PyLiteral::kInt || dim.number < 0)
      fail(where, "bad npy header dict: 'shape' must hold non-negative integers");
    out.shape.push_back(dim.number);
  }
  DtypeInfo d = parse_descr(descr->text, where);

  // Element count and byte size, refusing overflow (a corrupt header may claim anything).
  const size_t data_start = header_start + header_len;
  const uint64_t available = bytes.size() - data_start;
  uint64_t count = 1;
  bool overflow = false;
  for (int64_t dim : out.shape) overflow |= __builtin_mul_overflow(count, uint64_t(dim), &count);
  uint64_t needed = 0;
  overflow |= __builtin_mul_overflow(count, uint64_t(d.itemsize), &needed);
  if (overflow || needed != available)
    fail(where, "data size mismatch: shape " + shape_text(out.shape) + " of " + descr->text + " needs " +
                    (overflow ? std::string("more than 2^64") : std::to_string(needed)) +
                    " bytes, the file has " + std::to_string(available));
  const char* data = bytes.data() + data_start;
  const bool fortran_order = fortran->flag && out.shape.size() > 1;

  if (d.kind == 'U' || d.kind == 'S') {
    out.strings.resize(count);
    for (uint64_t i = 0; i < count; ++i) {
      const char* item = data + (fortran_order ? fortran_offset(int64_t(i), out.shape) : int64_t(i)) * d.itemsize;
      std::string& s = out.strings[i];
      if (d.kind == 'S') {
        s.assign(item, d.itemsize);
      } else {
        for (int64_t k = 0; k < d.itemsize; k += 4) {
          const auto* b = reinterpret_cast<const unsigned char*>(item + k);
          uint32_t cp = d.big_endian ? (uint32_t(b[0]) << 24 | uint32_t(b[1]) << 16 | uint32_t(b[2]) << 8 | b[3])
                                     : (uint32_t(b[3]) << 24 | uint32_t(b[2]) << 16 | uint32_t(b[1]) << 8 | b[0]);
          if (cp == 0) break;  // numpy pads with NULs
          append_utf8(s, cp, where);
        }
      }
      if (d.kind == 'S') s.erase(s.find_last_not_of('\0') + 1);
    }
    return out;
  }

  // Read the stored elements as they are (native width), then widen unsigned types.
  at::ScalarType stored = d.scalar;
  if (d.kind == 'u' && d.itemsize == 2) stored = at::kShort;
  if (d.kind == 'u' && d.itemsize == 4) stored = at::kInt;
  std::vector<int64_t> file_shape = out.shape;
  if (fortran_order) std::reverse(file_shape.begin(), file_shape.end());
  at::Tensor t = at::empty(file_shape, at::TensorOptions().dtype(stored));
  if (needed > 0) std::memcpy(t.data_ptr(), data, needed);
  if (d.big_endian && d.itemsize > 1) {
    auto* p = static_cast<char*>(t.data_ptr());
    for (uint64_t i = 0; i < count; ++i) std::reverse(p + i * d.itemsize, p + (i + 1) * d.itemsize);
  }
  if (d.kind == 'b') {  // torch requires bools to be 0 or 1
    auto* p = static_cast<uint8_t*>(t.data_ptr());
    for (uint64_t i = 0; i < count; ++i) p[i] = p[i] != 0;
  }
  if (d.kind == 'u' && d.itemsize == 2) t = t.to(at::kInt).bitwise_and(0xffff);
  if (d.kind == 'u' && d.itemsize == 4) t = t.to(at::kLong).bitwise_and(int64_t(0xffffffff));
  if (d.kind == 'u' && d.itemsize == 8 && count > 0 && t.lt(0).any().item<bool>())
    fail(where, "uint64 values above 2^63-1 cannot be represented (torch has no uint64)");
  if (fortran_order) {
    std::vector<int64_t> dims(out.shape.size());
    std::iota(dims.rbegin(), dims.rend(), 0);
    t = t.permute(dims).contiguous();
  }
  out.tensor = t;
  return out;
}

NpyValue read_npy(const std::string& path) { return parse_npy(read_file(path), path); }

namespace {
// numpy's key for an archive member: the name without its ".npy".
std::string npz_key(const std::string& name) {
  if (name.size() > 4 && name.compare(name.size() - 4, 4, ".npy") == 0) return name.substr(0, name.size() - 4);
  return name;
}
}  // namespace

NpzArchive read_npz(const std::string& path) {
  ZipReader zip(path);
  NpzArchive out;
  for (const auto& name : zip.names()) out[npz_key(name)] = parse_npy(zip.read(name), path + "[" + npz_key(name) + "]");
  return out;
}

NpzArchive read_npz(const std::string& path, const std::vector<std::string>& keys) {
  ZipReader zip(path);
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
  return npy_bytes(descr, t.sizes().vec(), data);
}

std::string serialize_npy_string(const std::string& value) {
  std::vector<uint32_t> cps = utf8_code_points(value);
  std::string data;
  for (uint32_t cp : cps)
    for (int i = 0; i < 4; ++i) data.push_back(char((cp >> (8 * i)) & 0xff));
  // numpy gives the empty string the dtype '<U1' (one NUL character).
  if (cps.empty()) data.assign(4, '\0');
  return npy_bytes("<U" + std::to_string(std::max<size_t>(cps.size(), 1)), {}, data);
}

void write_npy(const std::string& path, const at::Tensor& tensor) {
  std::string bytes;
  try {
    bytes = serialize_npy(tensor);
  } catch (const Error& e) {
    fail(path, e.what());
  }
  write_file_atomic(path, bytes);
}

void write_npz(const std::string& path, const std::map<std::string, at::Tensor>& arrays,
               const std::map<std::string, std::string>& strings, bool deflate) {
  ZipWriter zip;
  for (const auto& [key, tensor] : arrays) {
    try {
      zip.add(key + ".npy", serialize_npy(tensor), deflate);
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
  std::string kind = value.is_string() ? "string (" + value.dtype + ")" : dtype_name(value.tensor.scalar_type());
  return kind + (value.shape.empty() ? " scalar" : " array of shape " + shape_text(value.shape));
}

std::string npy_shape_text(const std::vector<int64_t>& shape) { return shape_text(shape); }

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
    fail(where + "[" + key + "]", "expected a numeric array of shape " + expected + ", got " + npy_describe(v));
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
