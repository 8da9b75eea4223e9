#include "render/render.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "core/progress.h"
#include "render/codecs.h"
#include "render/scene.h"
#include "sage/error.h"

namespace sage::render {

namespace {

const Rgb kTextColour{40, 40, 40};
const Rgb kPanelRule{175, 175, 175};

// The frame range and panels of one render, and the camera that serves every panel.
class Renderer {
 public:
  Renderer(const std::vector<Motion>& motions, const RenderOptions& options)
      : motions_(motions), options_(options) {
    if (motions.empty()) fail("render", "nothing to render");
    for (size_t i = 0; i < motions.size(); ++i) motions[i].validate(motions[i].label);
    panels_ = options.layout == Layout::kSide ? int(motions.size()) : 1;
    if (options.width < 16 || options.height < 16 || options.width > 8192 || options.height > 8192)
      fail("render", "image size " + std::to_string(options.width) + "x" + std::to_string(options.height) +
                         " outside 16..8192");
    if (options.width / panels_ < 64)
      fail("render", "image width " + std::to_string(options.width) + " is too narrow for " +
                         std::to_string(panels_) + " panels side by side");
    panel_width_ = options.width / panels_;
    floor_z_ = 1e30;
    for (const auto& m : motions) floor_z_ = std::min(floor_z_, floor_height(m));
    camera_ = follow_camera(motions.front(), floor_z_, double(panel_width_) / options.height);
    text_scale_ = options.height >= 300 ? 2 : 1;
  }

  int num_frames() const { return motions_.front().num_frames(); }
  double fps() const { return motions_.front().fps; }

  Image frame(int t) const {
    Image out(options_.width, options_.height, style_.sky_bottom);
    Image panel(panel_width_, options_.height);
    Camera cam = camera_.at(t, panel_width_, options_.height);
    for (int p = 0; p < panels_; ++p) {
      std::vector<DrawnMotion> drawn;
      for (size_t i = 0; i < motions_.size(); ++i)
        if (options_.layout == Layout::kOverlay || int(i) == p)
          drawn.push_back({&motions_[i], motion_colour(i), motions_[i].frame_at(t / fps())});
      draw_scene(panel, cam, drawn, floor_z_, style_, &motions_.front(), t);
      if (options_.layout == Layout::kSide) draw_panel_title(panel, motions_[p].label, motion_colour(p));
      blit(out, panel, p * panel_width_, 0);
      if (p > 0) fill_rect(out, p * panel_width_ - 1, 0, 2, options_.height, kPanelRule);
    }
    draw_legend(out);
    draw_clock(out, t);
    return out;
  }

  // Colours a GIF palette must reproduce well.
  std::vector<Rgb> palette_keys() const {
    std::vector<Rgb> keys{style_.marker, kTextColour, style_.grid};
    for (size_t i = 0; i < motions_.size(); ++i) {
      Rgb c = motion_colour(i);
      keys.push_back(c);
      keys.push_back(mix(c, {255, 255, 255}, 0.30));
      keys.push_back(mix(c, {0, 0, 0}, 0.12));
    }
    return keys;
  }

 private:
  int swatch_size() const { return 5 * text_scale_; }

  void draw_swatch(Image& img, int x, int y, Rgb c) const {
    int r = swatch_size();
    fill_disc(img, x + r, y + r, r + 1, mix(c, {0, 0, 0}, 0.45));
    fill_disc(img, x + r, y + r, r, c);
  }

  void draw_panel_title(Image& panel, const std::string& label, Rgb c) const {
    int pad = 6 * text_scale_, line = text_height(text_scale_);
    draw_swatch(panel, pad, pad + line / 2 - swatch_size(), c);
    draw_text(panel, pad + 2 * swatch_size() + 3 * text_scale_, pad, label, kTextColour, text_scale_);
  }

  // Overlay: every motion with its colour; both layouts: what the rings mean.
  void draw_legend(Image& img) const {
    const int s = text_scale_, pad = 6 * s, line = text_height(s) + 4 * s;
    std::vector<std::pair<std::string, const Rgb*>> rows;
    std::vector<Rgb> colours(motions_.size());
    if (options_.layout == Layout::kOverlay)
      for (size_t i = 0; i < motions_.size(); ++i) {
        colours[i] = motion_colour(i);
        rows.push_back({motions_[i].label, &colours[i]});
      }
    const bool rings = !motions_.front().tracked.empty();
    if (rings) rows.push_back({"tracked points", nullptr});
    if (rows.empty()) return;
    int w = 0;
    for (const auto& r : rows) w = std::max(w, text_width(r.first, s));
    w += 2 * swatch_size() + 3 * s + 2 * pad;
    int h = int(rows.size()) * line + 2 * pad - 4 * s;
    // Top-left when it lists the motions, else bottom-right out of the way.
    int x0 = options_.layout == Layout::kOverlay ? pad : img.width() - w - pad;
    int y0 = options_.layout == Layout::kOverlay ? pad : img.height() - h - pad;
    fill_rect(img, x0, y0, w, h, {255, 255, 255}, 0.7);
    for (size_t i = 0; i < rows.size(); ++i) {
      int x = x0 + pad, y = y0 + pad + int(i) * line;
      int cy = y + text_height(s) / 2;
      if (rows[i].second) {
        draw_swatch(img, x, cy - swatch_size(), *rows[i].second);
      } else {
        draw_ring(img, x + swatch_size(), cy, swatch_size(), 2.0 + s, {255, 255, 255}, 0.85);
        draw_ring(img, x + swatch_size(), cy, swatch_size(), 1.0 + s * 0.6, style_.marker);
      }
      draw_text(img, x + 2 * swatch_size() + 3 * s, y, rows[i].first, kTextColour, s);
    }
  }

  void draw_clock(Image& img, int t) const {
    char buf[96];
    std::snprintf(buf, sizeof buf, "frame %d/%d  %.2f s", t, num_frames() - 1, t / fps());
    const int s = text_scale_, pad = 6 * s;
    draw_text(img, pad, img.height() - pad - text_height(s), buf, kTextColour, s);
  }

  const std::vector<Motion>& motions_;
  RenderOptions options_;
  SceneStyle style_;
  CameraPath camera_;
  double floor_z_ = 0;
  int panels_ = 1, panel_width_ = 0, text_scale_ = 1;
};

// [begin, end) of the options within the reference's frames.
std::pair<int, int> frame_range(const RenderOptions& o, const Motion& reference, int frames) {
  int end = o.end < 0 ? frames : o.end;
  if (o.begin < 0 || o.begin >= frames || end > frames || end <= o.begin)
    fail(reference.source.empty() ? reference.label : reference.source,
         "frame range " + std::to_string(o.begin) + ":" + std::to_string(end) +
             " (--frames) is not within the motion's " + std::to_string(frames) + " frames");
  return {o.begin, end};
}

}  // namespace

Rgb motion_colour(size_t index) {
  static const Rgb colours[] = {{45, 105, 200}, {225, 100, 25}, {130, 70, 180}, {20, 140, 140}};
  return colours[index % 4];
}

Image render_frame(const std::vector<Motion>& motions, int frame, const RenderOptions& options) {
  Renderer renderer(motions, options);
  if (frame < 0 || frame >= renderer.num_frames())
    fail("render", "frame " + std::to_string(frame) + " is not within the motion's " +
                       std::to_string(renderer.num_frames()) + " frames");
  return renderer.frame(frame);
}

void render_to_file(const std::vector<Motion>& motions, const std::string& path,
                    const RenderOptions& options) {
  const std::string ext = extension_of(path);
  if (ext != ".png" && ext != ".gif" && ext != ".mp4")
    fail(path, "unsupported output format '" + ext + "' (expected .png, .gif or .mp4)");
  Renderer renderer(motions, options);
  auto [begin, end] = frame_range(options, motions.front(), renderer.num_frames());
  if (ext == ".png") {
    int frame = options.frame >= 0 ? options.frame : (begin + end - 1) / 2;
    if (frame >= renderer.num_frames())
      fail(path, "frame " + std::to_string(frame) + " is not within the motion's " +
                     std::to_string(renderer.num_frames()) + " frames");
    write_png(path, renderer.frame(frame));
    return;
  }
  int stride = options.stride;
  if (stride < 0) fail(path, "stride must be positive");
  // GIFs play well at 20-30 fps (60 fps data: every 3rd frame) and stay far smaller.
  if (stride == 0) stride = ext == ".gif" ? std::max(1, int(std::lround(renderer.fps() / 24))) : 1;
  auto writer = open_frame_writer(path, options.width, options.height, renderer.fps() / stride,
                                  renderer.palette_keys());
  const int count = (end - begin + stride - 1) / stride;
  std::unique_ptr<Progress> progress;
  if (options.progress) progress = std::make_unique<Progress>("render", count, "frames");
  for (int t = begin; t < end; t += stride) {
    writer->add_frame(renderer.frame(t));
    if (progress) progress->advance();
  }
  writer->finish();
  if (progress) progress->finish();
}

void render_comparison_gif(const data::PreparedSequence& sequence, const at::Tensor& pred_rot6d,
                           const std::string& path, const RenderOptions& options) {
  std::vector<Motion> motions{motion_from_sequence(sequence),
                              motion_from_prediction(sequence, pred_rot6d, path)};
  render_to_file(motions, path, options);
}

}  // namespace sage::render
