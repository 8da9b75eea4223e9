#pragma once
// Image and animation files: PNG (zlib, adaptive row filters), animated GIF (own LZW encoder,
// one fixed global palette, looping, frames cropped to what changed) and MP4 (raw frames piped
// to ffmpeg when it is on PATH). Every file is written atomically.
#include <memory>
#include <string>
#include <vector>

#include "render/raster.h"

namespace sage::render {

std::string encode_png(const Image& img);
void write_png(const std::string& path, const Image& img);

// A 255-colour palette (the 256th index is kept for transparency) that reproduces anti-aliased
// drawing of the `key` colours well: grays, ramps from each key colour to light and dark, and a
// colour cube for everything else.
std::vector<Rgb> make_palette(const std::vector<Rgb>& key_colours);

// Builds an animated GIF in memory. Frames after the first store only the bounding box of the
// pixels that changed (unchanged ones transparent), which keeps follow-camera clips small.
// With a tolerance, a pixel whose colour differs from the one shown by at most that much in
// every channel is left as shown: faint anti-aliased grid lines sliding under a moving camera
// then cost nothing, while bodies (high contrast) are redrawn exactly.
class GifEncoder {
 public:
  // palette: at most 255 colours; loop_count 0 = forever; tolerance 0 = exact frames.
  GifEncoder(int width, int height, std::vector<Rgb> palette, int loop_count = 0, int tolerance = 0);
  ~GifEncoder();
  GifEncoder(const GifEncoder&) = delete;
  GifEncoder& operator=(const GifEncoder&) = delete;
  // delay in hundredths of a second (GIF's unit).
  void add_frame(const Image& img, int delay_cs);
  int frame_count() const { return frames_; }
  // The finished file (trailer appended); the encoder is done afterwards.
  std::string finish();

 private:
  struct Quantizer;
  int width_, height_, tolerance_, frames_ = 0;
  std::vector<Rgb> palette_;
  std::unique_ptr<Quantizer> quantizer_;
  std::vector<uint8_t> previous_;  // palette indices of the last composed frame
  std::string out_;
};

// Splits an fps into per-frame GIF delays (hundredths) whose running sum tracks real time.
class GifClock {
 public:
  explicit GifClock(double fps) : fps_(fps > 0 ? fps : 30) {}
  int next_delay_cs();

 private:
  double fps_;
  long frames_ = 0, elapsed_cs_ = 0;
};

// A sink for animation frames, chosen by the file extension (.gif or .mp4).
class FrameWriter {
 public:
  virtual ~FrameWriter() = default;
  virtual void add_frame(const Image& img) = 0;
  virtual void finish() = 0;  // writes/closes the file; required for a complete output
};

// fps is the playback rate; palette_keys feed make_palette for GIF. Fails clearly for other
// extensions, and for .mp4 when ffmpeg is not on PATH.
std::unique_ptr<FrameWriter> open_frame_writer(const std::string& path, int width, int height, double fps,
                                               const std::vector<Rgb>& palette_keys);

// The full path of an executable found on PATH, or "" when absent.
std::string find_on_path(const std::string& program);

}  // namespace sage::render
