#pragma once
// Independent readers for what the render library writes: a GIF decoder (standard LZW, as any
// browser decodes it) and PNG decoding through /usr/bin/python3 with only zlib.
#include <gtest/gtest.h>

#include <cstdint>
#include <fstream>
#include <string>
#include <vector>

#include "test_util.h"

namespace sage::test {

struct GifFrame {
  int x = 0, y = 0, width = 0, height = 0, delay_cs = 0;
  bool has_transparency = false;
  int transparent = 0;
  std::vector<uint8_t> indices;
};

struct GifFile {
  int width = 0, height = 0;
  std::vector<uint8_t> palette;  // 3 bytes per entry
  bool loops = false;
  int loop_count = -1;
  std::vector<GifFrame> frames;
  std::string error;  // empty when the file decoded cleanly
};

inline std::vector<uint8_t> lzw_decode(const std::string& data, int min_code_size, size_t expected,
                                       std::string& error) {
  const int clear = 1 << min_code_size, end = clear + 1;
  std::vector<std::vector<uint8_t>> table;
  auto reset = [&] {
    table.assign(clear + 2, {});
    for (int i = 0; i < clear; ++i) table[i] = {uint8_t(i)};
  };
  reset();
  int code_size = min_code_size + 1, prev = -1;
  size_t bitpos = 0;
  std::vector<uint8_t> out;
  while (true) {
    if (bitpos + code_size > data.size() * 8) {
      error = "LZW data ended without an end code";
      return out;
    }
    int code = 0;
    for (int i = 0; i < code_size; ++i, ++bitpos)
      code |= ((static_cast<uint8_t>(data[bitpos / 8]) >> (bitpos % 8)) & 1) << i;
    if (code == clear) {
      reset();
      code_size = min_code_size + 1;
      prev = -1;
      continue;
    }
    if (code == end) break;
    std::vector<uint8_t> entry;
    if (code < int(table.size())) {
      entry = table[code];
      if (prev >= 0 && table.size() < 4096) {
        auto added = table[prev];
        added.push_back(entry[0]);
        table.push_back(added);
      }
    } else if (code == int(table.size()) && prev >= 0) {
      entry = table[prev];
      entry.push_back(table[prev][0]);
      if (table.size() < 4096) table.push_back(entry);
    } else {
      error = "LZW code " + std::to_string(code) + " not in the table";
      return out;
    }
    out.insert(out.end(), entry.begin(), entry.end());
    prev = code;
    if (int(table.size()) == (1 << code_size) && code_size < 12) ++code_size;
  }
  if (out.size() != expected)
    error = "decoded " + std::to_string(out.size()) + " pixels, expected " + std::to_string(expected);
  return out;
}

inline GifFile decode_gif(const std::string& s) {
  GifFile g;
  auto u8 = [&](size_t i) { return i < s.size() ? static_cast<uint8_t>(s[i]) : 0; };
  auto u16 = [&](size_t i) { return u8(i) | (u8(i + 1) << 8); };
  if (s.size() < 13 || s.compare(0, 6, "GIF89a") != 0) {
    g.error = "no GIF89a header";
    return g;
  }
  g.width = u16(6), g.height = u16(8);
  size_t pos = 13;
  if (u8(10) & 0x80) {
    size_t n = 3u << ((u8(10) & 7) + 1);
    g.palette.assign(s.begin() + pos, s.begin() + pos + n);
    pos += n;
  }
  GifFrame pending;
  auto read_blocks = [&](size_t& p) {
    std::string data;
    while (p < s.size() && u8(p) != 0) {
      data.append(s, p + 1, u8(p));
      p += 1 + u8(p);
    }
    ++p;
    return data;
  };
  while (pos < s.size()) {
    uint8_t tag = u8(pos++);
    if (tag == ';') return g;
    if (tag == '!') {
      uint8_t label = u8(pos++);
      if (label == 0xF9) {
        pending.has_transparency = u8(pos + 1) & 1;
        pending.delay_cs = u16(pos + 2);
        pending.transparent = u8(pos + 4);
      }
      size_t start = pos;
      std::string body = read_blocks(pos);
      if (label == 0xFF && s.compare(start + 1, 11, "NETSCAPE2.0") == 0) {
        g.loops = true;
        g.loop_count = u8(start + 14) | (u8(start + 15) << 8);
      }
      continue;
    }
    if (tag != ',') {
      g.error = "unexpected block 0x" + std::to_string(tag);
      return g;
    }
    GifFrame f = pending;
    pending = GifFrame();
    f.x = u16(pos), f.y = u16(pos + 2), f.width = u16(pos + 4), f.height = u16(pos + 6);
    uint8_t flags = u8(pos + 8);
    pos += 9;
    if (flags & 0x80) pos += 3u << ((flags & 7) + 1);
    int min_code_size = u8(pos++);
    std::string data = read_blocks(pos);
    f.indices = lzw_decode(data, min_code_size, size_t(f.width) * f.height, g.error);
    if (!g.error.empty()) return g;
    g.frames.push_back(std::move(f));
  }
  g.error = "no trailer";
  return g;
}

// Composes every frame onto the canvas (disposal "keep") and returns RGB bytes of the last.
inline std::vector<uint8_t> compose_gif(const GifFile& g, size_t frame_count) {
  std::vector<uint8_t> canvas(size_t(g.width) * g.height * 3, 0);
  for (size_t k = 0; k < frame_count && k < g.frames.size(); ++k) {
    const auto& f = g.frames[k];
    for (int y = 0; y < f.height; ++y)
      for (int x = 0; x < f.width; ++x) {
        int idx = f.indices[size_t(y) * f.width + x];
        if (f.has_transparency && idx == f.transparent) continue;
        size_t o = (size_t(f.y + y) * g.width + f.x + x) * 3;
        for (int c = 0; c < 3; ++c) canvas[o + c] = g.palette[idx * 3 + c];
      }
  }
  return canvas;
}

// A Python PNG reader using only zlib: decodes `png` (RGB or RGBA, 8-bit, any filter) and
// writes the RGB bytes row by row to `raw_out`, its first line "W H".
inline const char* kPythonPngReader = R"PY(
import struct, zlib
def read_png(path):
    d = open(path, 'rb').read()
    if d[:8] != b'\x89PNG\r\n\x1a\n': sys.exit('not a PNG signature')
    pos, idat = 8, b''
    while pos < len(d):
        n, = struct.unpack('>I', d[pos:pos + 4]); kind = d[pos + 4:pos + 8]; body = d[pos + 8:pos + 8 + n]
        if zlib.crc32(kind + body) != struct.unpack('>I', d[pos + 8 + n:pos + 12 + n])[0]: sys.exit('bad CRC')
        pos += 12 + n
        if kind == b'IHDR': w, h, depth, colour = struct.unpack('>IIBB', body[:10])
        elif kind == b'IDAT': idat += body
        elif kind == b'IEND': break
    if depth != 8 or colour not in (2, 6): sys.exit('unexpected PNG format')
    bpp = 3 if colour == 2 else 4
    raw = zlib.decompress(idat); stride = w * bpp; prev = bytearray(stride); rows = []; i = 0
    for y in range(h):
        f = raw[i]; line = bytearray(raw[i + 1:i + 1 + stride]); i += 1 + stride
        for x in range(stride):
            a = line[x - bpp] if x >= bpp else 0; b = prev[x]; c = prev[x - bpp] if x >= bpp else 0
            if f == 1: line[x] = (line[x] + a) & 255
            elif f == 2: line[x] = (line[x] + b) & 255
            elif f == 3: line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c; pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[x] = (line[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
            elif f != 0: sys.exit('bad filter %d' % f)
        rows.append(bytes(line if bpp == 3 else b''.join(line[k:k + 3] for k in range(0, stride, 4))))
        prev = line
    return w, h, rows
)PY";

struct DecodedPng {
  bool ok = false;
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;
  uint8_t at(int x, int y, int c) const { return rgb[(size_t(y) * width + x) * 3 + c]; }
};

inline DecodedPng decode_png_with_python(const std::string& png_path) {
  TempDir dir;
  std::string raw = dir.file("raw.bin");
  std::string script = std::string(kPythonPngReader) + "w, h, rows = read_png('" + png_path + "')\nopen('" +
                       raw + "', 'wb').write(('%d %d\\n' % (w, h)).encode() + b''.join(rows))\n";
  DecodedPng out;
  if (run_python(script) != 0) return out;
  std::string bytes = read_bytes(raw);
  size_t nl = bytes.find('\n');
  if (nl == std::string::npos || std::sscanf(bytes.c_str(), "%d %d", &out.width, &out.height) != 2)
    return out;
  out.rgb.assign(bytes.begin() + nl + 1, bytes.end());
  out.ok = out.rgb.size() == size_t(out.width) * out.height * 3;
  return out;
}

}  // namespace sage::test
