#include "render/codecs.h"

#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <unordered_map>

#include "core/files.h"
#include "sage/error.h"

namespace sage::render {

namespace {

void put_u32_be(std::string& s, uint32_t v) {
  for (int shift = 24; shift >= 0; shift -= 8) s.push_back(static_cast<char>((v >> shift) & 0xFF));
}

void put_u16_le(std::string& s, int v) {
  s.push_back(static_cast<char>(v & 0xFF));
  s.push_back(static_cast<char>((v >> 8) & 0xFF));
}

void png_chunk(std::string& out, const char* type, const std::string& data) {
  put_u32_be(out, static_cast<uint32_t>(data.size()));
  std::string body = std::string(type, 4) + data;
  out += body;
  put_u32_be(out,
             static_cast<uint32_t>(crc32(0, reinterpret_cast<const Bytef*>(body.data()), uInt(body.size()))));
}

int paeth(int a, int b, int c) {
  int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
  if (pa <= pb && pa <= pc) return a;
  return pb <= pc ? b : c;
}

// Filters one scanline with each PNG filter and keeps the one with the smallest sum of
// absolute (signed) residuals, the heuristic the PNG specification recommends.
void filter_row(const uint8_t* row, const uint8_t* prev, size_t n, std::string& out) {
  constexpr int bpp = 3;
  std::array<std::vector<uint8_t>, 5> candidates;
  long best_cost = -1;
  int best = 0;
  for (int f = 0; f < 5; ++f) {
    auto& c = candidates[f];
    c.resize(n);
    long cost = 0;
    for (size_t i = 0; i < n; ++i) {
      int a = i >= bpp ? row[i - bpp] : 0, b = prev ? prev[i] : 0;
      int cc = (i >= bpp && prev) ? prev[i - bpp] : 0;
      int pred = f == 0 ? 0 : f == 1 ? a : f == 2 ? b : f == 3 ? (a + b) / 2 : paeth(a, b, cc);
      c[i] = static_cast<uint8_t>(row[i] - pred);
      cost += std::abs(static_cast<int8_t>(c[i]));
    }
    if (best_cost < 0 || cost < best_cost) best_cost = cost, best = f;
  }
  out.push_back(static_cast<char>(best));
  out.append(reinterpret_cast<const char*>(candidates[best].data()), n);
}

}  // namespace

std::string encode_png(const Image& img) {
  if (img.empty()) fail("png", "cannot encode an empty image");
  const size_t stride = static_cast<size_t>(img.width()) * 3;
  std::string raw;
  raw.reserve((stride + 1) * img.height());
  const uint8_t* data = img.rgb().data();
  for (int y = 0; y < img.height(); ++y)
    filter_row(data + y * stride, y > 0 ? data + (y - 1) * stride : nullptr, stride, raw);

  uLongf packed_size = compressBound(uLong(raw.size()));
  std::string packed(packed_size, '\0');
  if (compress2(reinterpret_cast<Bytef*>(&packed[0]), &packed_size,
                reinterpret_cast<const Bytef*>(raw.data()), uLong(raw.size()), 9) != Z_OK)
    fail("png", "zlib compression failed");
  packed.resize(packed_size);

  std::string out("\x89PNG\r\n\x1a\n", 8);
  std::string header;
  put_u32_be(header, uint32_t(img.width()));
  put_u32_be(header, uint32_t(img.height()));
  header += std::string("\x08\x02\x00\x00\x00", 5);  // 8-bit RGB, deflate, no interlace
  png_chunk(out, "IHDR", header);
  png_chunk(out, "IDAT", packed);
  png_chunk(out, "IEND", "");
  return out;
}

void write_png(const std::string& path, const Image& img) { write_file_atomic(path, encode_png(img)); }

// ---------------------------------------------------------------------------------------------
// GIF

std::vector<Rgb> make_palette(const std::vector<Rgb>& key_colours) {
  std::vector<Rgb> palette;
  auto add = [&](Rgb c) {
    if (palette.size() < 255 && std::find(palette.begin(), palette.end(), c) == palette.end())
      palette.push_back(c);
  };
  for (int i = 0; i < 64; ++i) {
    auto v = static_cast<uint8_t>(std::lround(i * 255.0 / 63));
    add({v, v, v});
  }
  const Rgb light{235, 235, 235}, dark{20, 20, 20};
  for (Rgb key : key_colours) {
    for (int i = 1; i <= 12; ++i) add(mix(light, key, i / 12.0));
    for (int i = 1; i <= 6; ++i) add(mix(key, dark, i / 7.0));
  }
  for (int r = 0; r < 6; ++r)
    for (int g = 0; g < 6; ++g)
      for (int b = 0; b < 6; ++b) add({uint8_t(r * 51), uint8_t(g * 51), uint8_t(b * 51)});
  return palette;
}

// Nearest palette colour, remembered per colour: drawn frames hold a few thousand distinct
// colours (anti-aliased edges), and palette colours map to themselves exactly.
struct GifEncoder::Quantizer {
  const std::vector<Rgb>& palette;
  std::unordered_map<uint32_t, uint8_t> cache;
  explicit Quantizer(const std::vector<Rgb>& p) : palette(p) {}
  uint8_t operator()(const uint8_t* rgb) {
    uint32_t key = (uint32_t(rgb[0]) << 16) | (uint32_t(rgb[1]) << 8) | rgb[2];
    auto it = cache.find(key);
    if (it != cache.end()) return it->second;
    long best = -1;
    uint8_t best_index = 0;
    for (size_t i = 0; i < palette.size(); ++i) {
      long dr = palette[i].r - rgb[0], dg = palette[i].g - rgb[1], db = palette[i].b - rgb[2];
      long d = 3 * dr * dr + 4 * dg * dg + 2 * db * db;  // rough perceptual weights
      if (best < 0 || d < best) best = d, best_index = static_cast<uint8_t>(i);
    }
    cache.emplace(key, best_index);
    return best_index;
  }
};

namespace {

constexpr uint8_t kTransparent = 255;
constexpr int kMinCodeSize = 8;

// GIF's LZW with variable code width (9..12 bits) and a clear code when the table fills.
class LzwWriter {
 public:
  explicit LzwWriter(std::string& out) : out_(out) {}

  void encode(const std::vector<uint8_t>& indices) {
    reset_table();
    emit(kClear);
    int current = -1;
    for (uint8_t px : indices) {
      if (current < 0) {
        current = px;
        continue;
      }
      int key = (current << 8) | px;
      int found = lookup(key);
      if (found >= 0) {
        current = found;
        continue;
      }
      emit(current);
      insert(key, next_code_);
      if (next_code_ == (1 << code_size_) && code_size_ < 12) ++code_size_;
      if (++next_code_ == 4096) {
        emit(kClear);
        reset_table();
      }
      current = px;
    }
    if (current >= 0) {
      emit(current);
      // The decoder adds one more entry on reading that code and may widen before the end.
      if (next_code_ == (1 << code_size_) && code_size_ < 12) ++code_size_;
    }
    emit(kEnd);
    if (bit_count_ > 0) push_byte(static_cast<uint8_t>(bits_));
    flush_block();
    out_.push_back('\0');  // block terminator
  }

 private:
  static constexpr int kClear = 1 << kMinCodeSize, kEnd = kClear + 1;
  static constexpr int kHashSize = 8191;  // prime, above the 4096 codes

  void reset_table() {
    keys_.assign(kHashSize, -1);
    codes_.assign(kHashSize, 0);
    next_code_ = kEnd + 1;
    code_size_ = kMinCodeSize + 1;
  }
  int slot(int key) const {
    int h = static_cast<int>((static_cast<unsigned>(key) * 2654435761u) % kHashSize);
    while (keys_[h] != -1 && keys_[h] != key) h = (h + 1) % kHashSize;
    return h;
  }
  int lookup(int key) const {
    int h = slot(key);
    return keys_[h] == key ? codes_[h] : -1;
  }
  void insert(int key, int code) {
    int h = slot(key);
    keys_[h] = key;
    codes_[h] = code;
  }
  void emit(int code) {
    bits_ |= static_cast<uint32_t>(code) << bit_count_;
    bit_count_ += code_size_;
    while (bit_count_ >= 8) {
      push_byte(static_cast<uint8_t>(bits_ & 0xFF));
      bits_ >>= 8;
      bit_count_ -= 8;
    }
  }
  void push_byte(uint8_t b) {
    block_.push_back(static_cast<char>(b));
    if (block_.size() == 255) flush_block();
  }
  void flush_block() {
    if (block_.empty()) return;
    out_.push_back(static_cast<char>(block_.size()));
    out_ += block_;
    block_.clear();
  }

  std::string& out_;
  std::string block_;
  std::vector<int> keys_, codes_;
  int next_code_ = 0, code_size_ = 0;
  uint32_t bits_ = 0;
  int bit_count_ = 0;
};

}  // namespace

GifEncoder::GifEncoder(int width, int height, std::vector<Rgb> palette, int loop_count, int tolerance)
    : width_(width), height_(height), tolerance_(tolerance), palette_(std::move(palette)) {
  if (width <= 0 || height <= 0 || width > 65535 || height > 65535)
    fail("gif", "image size " + std::to_string(width) + "x" + std::to_string(height) + " outside 1..65535");
  if (palette_.empty() || palette_.size() > 255) fail("gif", "palette must have 1..255 colours");
  quantizer_ = std::make_unique<Quantizer>(palette_);
  out_ = "GIF89a";
  put_u16_le(out_, width);
  put_u16_le(out_, height);
  out_.push_back(static_cast<char>(0xF7));  // global table of 256 entries, 8-bit colour
  out_.push_back('\0');                     // background index
  out_.push_back('\0');                     // square pixels
  for (int i = 0; i < 256; ++i) {
    Rgb c = i < int(palette_.size()) ? palette_[i] : Rgb{};
    out_.push_back(static_cast<char>(c.r));
    out_.push_back(static_cast<char>(c.g));
    out_.push_back(static_cast<char>(c.b));
  }
  // NETSCAPE2.0 application extension: loop count.
  out_ += std::string("\x21\xFF\x0BNETSCAPE2.0\x03\x01", 16);
  put_u16_le(out_, loop_count);
  out_.push_back('\0');
}

GifEncoder::~GifEncoder() = default;

void GifEncoder::add_frame(const Image& img, int delay_cs) {
  if (img.width() != width_ || img.height() != height_)
    fail("gif", "frame size " + std::to_string(img.width()) + "x" + std::to_string(img.height()) +
                    " differs from the animation's " + std::to_string(width_) + "x" +
                    std::to_string(height_));
  const size_t n = static_cast<size_t>(width_) * height_;
  std::vector<uint8_t> indices(n);
  const uint8_t* rgb = img.rgb().data();
  for (size_t i = 0; i < n; ++i) indices[i] = (*quantizer_)(rgb + 3 * i);

  if (frames_ > 0 && tolerance_ > 0)
    for (size_t i = 0; i < n; ++i) {
      const Rgb a = palette_[indices[i]], b = palette_[previous_[i]];
      if (std::abs(a.r - b.r) <= tolerance_ && std::abs(a.g - b.g) <= tolerance_ &&
          std::abs(a.b - b.b) <= tolerance_)
        indices[i] = previous_[i];
    }

  // The region to store: everything for the first frame, else the box of changed pixels.
  int x0 = 0, y0 = 0, x1 = width_ - 1, y1 = height_ - 1;
  if (frames_ > 0) {
    x0 = width_, y0 = height_, x1 = -1, y1 = -1;
    for (int y = 0; y < height_; ++y)
      for (int x = 0; x < width_; ++x) {
        size_t i = static_cast<size_t>(y) * width_ + x;
        if (indices[i] != previous_[i]) {
          x0 = std::min(x0, x), x1 = std::max(x1, x);
          y0 = std::min(y0, y), y1 = std::max(y1, y);
        }
      }
    if (x1 < 0) x0 = y0 = x1 = y1 = 0;  // nothing changed: one transparent pixel
  }
  const int w = x1 - x0 + 1, h = y1 - y0 + 1;
  std::vector<uint8_t> region;
  region.reserve(static_cast<size_t>(w) * h);
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x) {
      size_t i = static_cast<size_t>(y) * width_ + x;
      region.push_back(frames_ > 0 && indices[i] == previous_[i] ? kTransparent : indices[i]);
    }

  // Graphic control extension: keep the previous frame under this one, transparent index.
  out_ += std::string("\x21\xF9\x04", 3);
  out_.push_back(static_cast<char>((1 << 2) | 1));
  put_u16_le(out_, std::clamp(delay_cs, 0, 65535));
  out_.push_back(static_cast<char>(kTransparent));
  out_.push_back('\0');
  // Image descriptor, no local colour table.
  out_.push_back(',');
  put_u16_le(out_, x0);
  put_u16_le(out_, y0);
  put_u16_le(out_, w);
  put_u16_le(out_, h);
  out_.push_back('\0');
  out_.push_back(static_cast<char>(kMinCodeSize));
  LzwWriter(out_).encode(region);

  previous_ = std::move(indices);
  ++frames_;
}

std::string GifEncoder::finish() {
  out_.push_back(';');
  return std::move(out_);
}

int GifClock::next_delay_cs() {
  ++frames_;
  long target = std::lround(frames_ * 100.0 / fps_);
  int delay = static_cast<int>(std::max(1L, target - elapsed_cs_));
  elapsed_cs_ += delay;
  return delay;
}

// ---------------------------------------------------------------------------------------------
// Frame writers

std::string find_on_path(const std::string& program) {
  const char* path = std::getenv("PATH");
  if (!path) return "";
  std::string dirs = path;
  size_t start = 0;
  while (start <= dirs.size()) {
    size_t end = dirs.find(':', start);
    if (end == std::string::npos) end = dirs.size();
    std::string dir = dirs.substr(start, end - start);
    if (!dir.empty()) {
      std::string candidate = dir + "/" + program;
      if (::access(candidate.c_str(), X_OK) == 0 && std::filesystem::is_regular_file(candidate))
        return candidate;
    }
    start = end + 1;
  }
  return "";
}

namespace {

// Colour change below which a GIF pixel keeps what it shows (see GifEncoder): about a
// third smaller files for follow-camera renders, no visible change on the bodies.
constexpr int kRenderTolerance = 12;

class GifFileWriter : public FrameWriter {
 public:
  GifFileWriter(std::string path, int width, int height, double fps, const std::vector<Rgb>& keys)
      : path_(std::move(path)),
        encoder_(width, height, make_palette(keys), 0, kRenderTolerance),
        clock_(fps) {}
  void add_frame(const Image& img) override { encoder_.add_frame(img, clock_.next_delay_cs()); }
  void finish() override { write_file_atomic(path_, encoder_.finish()); }

 private:
  std::string path_;
  GifEncoder encoder_;
  GifClock clock_;
};

std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

// Raw RGB frames into ffmpeg's stdin, H.264 into a temporary file renamed on success.
class Mp4Writer : public FrameWriter {
 public:
  Mp4Writer(std::string path, int width, int height, double fps)
      : path_(std::move(path)), width_(width), height_(height) {
    std::string ffmpeg = find_on_path("ffmpeg");
    if (ffmpeg.empty()) fail(path_, "MP4 output needs ffmpeg on PATH (not found); write a .gif instead");
    if (width % 2 || height % 2)
      fail(path_, "MP4 (yuv420p) needs an even width and height, got " + std::to_string(width) + "x" +
                      std::to_string(height));
    std::filesystem::path target(path_);
    if (target.has_parent_path()) std::filesystem::create_directories(target.parent_path());
    std::random_device rd;
    temp_ = path_ + ".tmp" + std::to_string(rd()) + ".mp4";
    char rate[32];
    std::snprintf(rate, sizeof(rate), "%.6g", fps > 0 ? fps : 30.0);
    std::string cmd = shell_quote(ffmpeg) + " -loglevel error -y -f rawvideo -pix_fmt rgb24 -s " +
                      std::to_string(width) + "x" + std::to_string(height) + " -r " + rate +
                      " -i - -an -c:v libx264 -pix_fmt yuv420p -movflags +faststart " + shell_quote(temp_);
    pipe_ = popen(cmd.c_str(), "w");
    if (!pipe_) fail(path_, "cannot start ffmpeg");
    previous_sigpipe_ = std::signal(SIGPIPE, SIG_IGN);  // ffmpeg exiting must not kill us
  }
  ~Mp4Writer() override {
    if (pipe_) {
      pclose(pipe_);
      std::signal(SIGPIPE, previous_sigpipe_);
    }
    std::error_code ec;
    if (!temp_.empty()) std::filesystem::remove(temp_, ec);
  }
  void add_frame(const Image& img) override {
    if (img.width() != width_ || img.height() != height_) fail(path_, "frame size changed");
    const auto& rgb = img.rgb();
    if (std::fwrite(rgb.data(), 1, rgb.size(), pipe_) != rgb.size())
      fail(path_, "ffmpeg stopped accepting frames (see its message above)");
  }
  void finish() override {
    int status = pclose(pipe_);
    pipe_ = nullptr;
    std::signal(SIGPIPE, previous_sigpipe_);
    if (status != 0) fail(path_, "ffmpeg failed (exit status " + std::to_string(status) + ")");
    std::filesystem::rename(temp_, path_);
    temp_.clear();
  }

 private:
  std::string path_, temp_;
  int width_, height_;
  FILE* pipe_ = nullptr;
  void (*previous_sigpipe_)(int) = SIG_DFL;
};

std::string lower_extension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext;
}

}  // namespace

std::unique_ptr<FrameWriter> open_frame_writer(const std::string& path, int width, int height, double fps,
                                               const std::vector<Rgb>& palette_keys) {
  std::string ext = lower_extension(path);
  if (ext == ".gif") return std::make_unique<GifFileWriter>(path, width, height, fps, palette_keys);
  if (ext == ".mp4") return std::make_unique<Mp4Writer>(path, width, height, fps);
  fail(path, "unsupported animation format '" + ext + "' (expected .gif or .mp4)");
}

}  // namespace sage::render
