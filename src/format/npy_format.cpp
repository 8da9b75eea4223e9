#include "format/npy_format.h"

#include <algorithm>
#include <cstring>
#include <limits>

#include "sage/error.h"

namespace sage::format {

namespace {

const char kMagic[] = "\x93NUMPY";
constexpr size_t kMagicSize = 6;
constexpr int kMaxHeaderDepth = 16;  // nesting limit: a malicious "((((..." must not overflow the stack

// --- The header: a Python dict literal such as
//     {'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }
struct PyLiteral {
  enum Kind { kString, kBool, kInt, kNone, kSequence, kDict } kind = kNone;
  std::string text;              // kString
  bool flag = false;             // kBool
  int64_t number = 0;            // kInt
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

std::string shape_text_of(const std::vector<int64_t>& shape) {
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
    if (extra < 0 || i + extra >= s.size()) throw Error("string is not valid UTF-8");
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

// The kind and item size of `a.descr`, refusing what no reader here handles.
void parse_descr(NpyArray& a, const std::string& where) {
  const std::string& descr = a.descr;
  if (descr.size() < 2) fail(where, "bad npy dtype '" + descr + "'");
  size_t at = 0;
  if (descr[0] == '<' || descr[0] == '>' || descr[0] == '|' || descr[0] == '=') {
    a.big_endian = descr[0] == '>';
    at = 1;
  }
  a.kind = descr[at];
  std::string size_text = descr.substr(at + 1);
  if (a.kind == 'O') fail(where, "object arrays (pickled) are not supported");
  bool digits = !size_text.empty() && size_text.size() <= 9 &&
                std::all_of(size_text.begin(), size_text.end(), [](char c) { return c >= '0' && c <= '9'; });
  auto unsupported = [&]() {
    fail(where, "unsupported dtype '" + descr +
                    "' (supported: float16/32/64, int8..int64, uint8..uint64, bool, unicode and "
                    "byte strings)");
  };
  if (!digits) unsupported();
  a.itemsize = std::stoll(size_text);
  const int64_t n = a.itemsize;
  switch (a.kind) {
    case 'f':
      if (n != 2 && n != 4 && n != 8) unsupported();
      break;
    case 'i':
    case 'u':
      if (n != 1 && n != 2 && n != 4 && n != 8) unsupported();
      break;
    case 'b':
      if (n != 1) unsupported();
      break;
    case 'U':
      a.itemsize *= 4;  // UCS-4 characters
      break;
    case 'S': break;
    default: unsupported();
  }
}

// IEEE half to float, exactly (subnormals, infinities and NaN included).
float half_to_float(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000u) << 16;
  uint32_t exponent = (h >> 10) & 0x1fu, mantissa = h & 0x3ffu, bits;
  if (exponent == 0x1f) {
    bits = sign | 0x7f800000u | (mantissa << 13);
  } else if (exponent != 0) {
    bits = sign | ((exponent + 112) << 23) | (mantissa << 13);
  } else if (mantissa == 0) {
    bits = sign;
  } else {  // subnormal: normalise
    exponent = 113;
    while (!(mantissa & 0x400u)) {
      mantissa <<= 1;
      --exponent;
    }
    bits = sign | (exponent << 23) | ((mantissa & 0x3ffu) << 13);
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

}  // namespace

std::string npy_bytes(const std::string& descr, const std::vector<int64_t>& shape, const std::string& data) {
  std::string header =
      "{'descr': '" + descr + "', 'fortran_order': False, 'shape': " + shape_text_of(shape) + ", }";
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

std::string npy_shape_text(const std::vector<int64_t>& shape) { return shape_text_of(shape); }

std::string npy_string_bytes(const std::string& value) {
  std::vector<uint32_t> cps = utf8_code_points(value);
  std::string data;
  for (uint32_t cp : cps)
    for (int i = 0; i < 4; ++i) data.push_back(char((cp >> (8 * i)) & 0xff));
  // numpy gives the empty string the dtype '<U1' (one NUL character).
  if (cps.empty()) data.assign(4, '\0');
  return npy_bytes("<U" + std::to_string(std::max<size_t>(cps.size(), 1)), {}, data);
}

std::string npy_dtype_name(const NpyArray& a) {
  if (a.is_string()) return "string (" + a.descr + ")";
  if (a.kind == 'b') return "bool";
  const std::string bits = std::to_string(a.itemsize * 8);
  return (a.kind == 'f' ? "float" : a.kind == 'i' ? "int" : "uint") + bits;
}

NpyArray parse_npy_array(const std::string& bytes, const std::string& where) {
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
    if (key == "descr")
      descr = &value;
    else if (key == "fortran_order")
      fortran = &value;
    else if (key == "shape")
      shape = &value;
  }
  if (!descr || !fortran || !shape)
    fail(where, "bad npy header dict: needs 'descr', 'fortran_order' and 'shape'");
  if (descr->kind == PyLiteral::kSequence) fail(where, "structured dtypes (record arrays) are not supported");
  if (descr->kind != PyLiteral::kString) fail(where, "bad npy header dict: 'descr' is not a string");
  if (fortran->kind != PyLiteral::kBool)
    fail(where, "bad npy header dict: 'fortran_order' is not True/False");
  if (shape->kind != PyLiteral::kSequence || shape->is_list)
    fail(where, "bad npy header dict: 'shape' is not a tuple");

  NpyArray out;
  out.descr = descr->text;
  for (const auto& dim : shape->items) {
    if (dim.kind != PyLiteral::kInt || dim.number < 0)
      fail(where, "bad npy header dict: 'shape' must hold non-negative integers");
    out.shape.push_back(dim.number);
  }
  parse_descr(out, where);

  // Element count and byte size, refusing overflow (a corrupt header may claim anything).
  const size_t data_start = header_start + header_len;
  const uint64_t available = bytes.size() - data_start;
  uint64_t count = 1;
  bool overflow = false;
  for (int64_t dim : out.shape) overflow |= __builtin_mul_overflow(count, uint64_t(dim), &count);
  uint64_t needed = 0;
  overflow |= __builtin_mul_overflow(count, uint64_t(out.itemsize), &needed);
  if (overflow || needed != available)
    fail(where, "data size mismatch: shape " + shape_text_of(out.shape) + " of " + out.descr + " needs " +
                    (overflow ? std::string("more than 2^64") : std::to_string(needed)) +
                    " bytes, the file has " + std::to_string(available));
  out.count = count;
  out.fortran_order = fortran->flag && out.shape.size() > 1;
  const char* data = bytes.data() + data_start;
  if (!out.is_string()) {
    out.data.assign(data, needed);
    return out;
  }
  out.strings.resize(count);
  for (uint64_t i = 0; i < count; ++i) {
    const int64_t position = out.fortran_order ? fortran_offset(int64_t(i), out.shape) : int64_t(i);
    const char* item = data + position * out.itemsize;
    std::string& s = out.strings[i];
    if (out.kind == 'S') {
      s.assign(item, out.itemsize);
      s.erase(s.find_last_not_of('\0') + 1);
      continue;
    }
    for (int64_t k = 0; k < out.itemsize; k += 4) {
      const auto* b = reinterpret_cast<const unsigned char*>(item + k);
      uint32_t cp = out.big_endian
                        ? (uint32_t(b[0]) << 24 | uint32_t(b[1]) << 16 | uint32_t(b[2]) << 8 | b[3])
                        : (uint32_t(b[3]) << 24 | uint32_t(b[2]) << 16 | uint32_t(b[1]) << 8 | b[0]);
      if (cp == 0) break;  // numpy pads with NULs
      append_utf8(s, cp, where);
    }
  }
  return out;
}

namespace {

// Element i (C order) of a numeric array as a double.
double element(const NpyArray& a, uint64_t i) {
  const int64_t position = a.fortran_order ? fortran_offset(int64_t(i), a.shape) : int64_t(i);
  unsigned char item[8] = {0};
  // The header check allows items of 1-8 bytes; the bound also tells the compiler so.
  const size_t size = std::min(size_t(a.itemsize), sizeof item);
  std::memcpy(item, a.data.data() + position * a.itemsize, size);
  if (a.big_endian) std::reverse(item, item + size);
  auto as = [&](auto value) {
    std::memcpy(&value, item, sizeof value);
    return double(value);
  };
  switch (a.kind) {
    case 'f':
      if (a.itemsize == 2) {
        uint16_t h;
        std::memcpy(&h, item, 2);
        return half_to_float(h);
      }
      return a.itemsize == 4 ? as(float()) : as(double());
    case 'i':
      return a.itemsize == 1   ? as(int8_t())
             : a.itemsize == 2 ? as(int16_t())
             : a.itemsize == 4 ? as(int32_t())
                               : as(int64_t());
    case 'u':
      return a.itemsize == 1   ? as(uint8_t())
             : a.itemsize == 2 ? as(uint16_t())
             : a.itemsize == 4 ? as(uint32_t())
                               : as(uint64_t());
    default:  // bool
      return item[0] != 0 ? 1.0 : 0.0;
  }
}

}  // namespace

std::vector<float> npy_float32(const NpyArray& a, const std::string& where) {
  if (a.kind != 'f') fail(where, "expected a float array, got " + npy_dtype_name(a));
  std::vector<float> out(a.count);
  for (uint64_t i = 0; i < a.count; ++i) out[i] = float(element(a, i));
  return out;
}

std::vector<double> npy_float64(const NpyArray& a, const std::string& where) {
  if (a.is_string()) fail(where, "expected a numeric array, got " + npy_dtype_name(a));
  std::vector<double> out(a.count);
  for (uint64_t i = 0; i < a.count; ++i) out[i] = element(a, i);
  return out;
}

}  // namespace sage::format
