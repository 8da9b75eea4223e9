#pragma once
// `sage view`: one self-contained HTML page that plays motions together in three.js (embedded
// in the page, nothing fetched): orbit camera, timeline scrubbing, play/pause, speed, overlay or
// side by side, camera following the first motion. Joint positions are precomputed here and
// embedded as base64 float32.
#include <string>
#include <vector>

#include "render/motion.h"
#include "render/render.h"

namespace sage::render {

struct ViewerOptions {
  std::string title = "sage view";
  Layout layout = Layout::kOverlay;  // the page's initial layout (it can switch)
};

std::string viewer_html(const std::vector<Motion>& motions, const ViewerOptions& options = {});
void write_viewer(const std::string& path, const std::vector<Motion>& motions,
                  const ViewerOptions& options = {});

// Standard base64 with padding.
std::string base64_encode(const void* data, size_t size);

}  // namespace sage::render
