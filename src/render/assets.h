#pragma once
// Files embedded into the binary at build time (cmake/embed_assets.cmake): the three.js build
// (third_party/three) and the `sage view` page template (web/viewer.html).
#include <cstddef>
#include <string_view>

namespace sage::render::assets {

extern const unsigned char three_js[];
extern const std::size_t three_js_size;
extern const unsigned char viewer_html[];
extern const std::size_t viewer_html_size;

inline std::string_view text(const unsigned char* bytes, std::size_t size) {
  return {reinterpret_cast<const char*>(bytes), size};
}

}  // namespace sage::render::assets
