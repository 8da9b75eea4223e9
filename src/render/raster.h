#pragma once
// A small software rasteriser: an RGB image with anti-aliased thick lines, discs and rings
// (coverage from the exact distance to the shape, so edges are smooth without supersampling)
// and text in a built-in 5x7 bitmap font. Everything clips to the image, so callers may draw
// partly or wholly outside it.
#include <cstdint>
#include <string>
#include <vector>

namespace sage::render {

struct Rgb {
  uint8_t r = 0, g = 0, b = 0;
  bool operator==(const Rgb& o) const { return r == o.r && g == o.g && b == o.b; }
  bool operator!=(const Rgb& o) const { return !(*this == o); }
};

// (1-t) a + t b per channel.
Rgb mix(Rgb a, Rgb b, double t);

class Image {
 public:
  Image() = default;
  Image(int width, int height, Rgb fill = {255, 255, 255});
  int width() const { return width_; }
  int height() const { return height_; }
  bool empty() const { return width_ == 0 || height_ == 0; }
  Rgb at(int x, int y) const;
  void set(int x, int y, Rgb c);
  // Alpha-blends c over the pixel (alpha in [0,1]); outside the image nothing happens.
  void blend(int x, int y, Rgb c, double alpha);
  // Row-major RGB bytes, 3 per pixel.
  const std::vector<uint8_t>& rgb() const { return rgb_; }

 private:
  int width_ = 0, height_ = 0;
  std::vector<uint8_t> rgb_;
};

void fill_rect(Image& img, int x, int y, int w, int h, Rgb c, double alpha = 1.0);
// Top-to-bottom gradient from `top` to `bottom`.
void fill_vertical_gradient(Image& img, Rgb top, Rgb bottom);
// Copies `src` into `dst` with its top-left corner at (x, y).
void blit(Image& dst, const Image& src, int x, int y);

// A segment with round caps, `width` pixels wide, pixel centres at integer + 0.5.
void draw_line(Image& img, double x0, double y0, double x1, double y1, double width, Rgb c,
               double alpha = 1.0);
void fill_disc(Image& img, double cx, double cy, double radius, Rgb c, double alpha = 1.0);
// An annulus centred on radius `radius`, `thickness` pixels wide.
void draw_ring(Image& img, double cx, double cy, double radius, double thickness, Rgb c, double alpha = 1.0);

// Text in the 5x7 font, each font pixel drawn as a scale x scale block; (x, y) is the top-left
// corner, text_height the cap height (g, j, p, q, y hang two font rows below it). Characters
// outside printable ASCII draw as '?'.
constexpr int kGlyphWidth = 5, kGlyphHeight = 7, kGlyphAdvance = 6;
void draw_text(Image& img, int x, int y, const std::string& text, Rgb c, int scale = 1);
int text_width(const std::string& text, int scale = 1);
int text_height(int scale = 1);

}  // namespace sage::render
