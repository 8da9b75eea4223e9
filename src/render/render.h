#pragma once
// Renders motions to images without a display: a still PNG, or an animated GIF / MP4, with the
// bodies side by side (one panel each, the same camera) or overlaid in one panel, a legend, and
// the tracked points (head and wrists of the first motion) ringed. The first motion is the
// reference: the camera follows it and its frame rate sets the timeline.
#include <ATen/ATen.h>

#include <string>
#include <vector>

#include "data/sequence.h"
#include "render/motion.h"
#include "render/raster.h"

namespace sage::render {

enum class Layout { kSide, kOverlay };

struct RenderOptions {
  int width = 640, height = 360;  // the whole image
  Layout layout = Layout::kSide;
  int begin = 0, end = -1;  // frames [begin, end) of the reference; -1: to its end
  int stride = 0;           // every stride-th frame; 0: GIF 20-30 fps, MP4 all
  int frame = -1;           // still image: this frame, -1: middle of [begin, end)
  bool progress = false;    // progress bar on stderr
};

// Colour of the i-th motion (ground truth first: blue, then orange, purple, teal).
Rgb motion_colour(size_t index);

// One frame of the reference timeline.
Image render_frame(const std::vector<Motion>& motions, int frame, const RenderOptions& options);

// By the extension of `path`: .png a still (options.frame), .gif / .mp4 an animation of
// options' frame range and stride. Atomic; fails clearly on a bad range or format.
void render_to_file(const std::vector<Motion>& motions, const std::string& path,
                    const RenderOptions& options);

// Ground truth of `sequence` and a prediction for it (T,132) of 6D local rotations, side by
// side, as an animated GIF (or MP4 by the extension): for `sage eval --render`.
void render_comparison_gif(const data::PreparedSequence& sequence, const at::Tensor& pred_rot6d,
                           const std::string& path, const RenderOptions& options = {});

}  // namespace sage::render
