#include "render/viewer.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <tuple>
#include <cstdio>

#include "core/files.h"
#include "render/assets.h"
#include "render/scene.h"
#include "sage/error.h"

namespace sage::render {

std::string base64_encode(const void* data, size_t size) {
  static const char* kAlphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  const auto* p = static_cast<const unsigned char*>(data);
  std::string out;
  out.reserve((size + 2) / 3 * 4);
  for (size_t i = 0; i < size; i += 3) {
    uint32_t v = uint32_t(p[i]) << 16;
    if (i + 1 < size) v |= uint32_t(p[i + 1]) << 8;
    if (i + 2 < size) v |= p[i + 2];
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += i + 1 < size ? kAlphabet[(v >> 6) & 63] : '=';
    out += i + 2 < size ? kAlphabet[v & 63] : '=';
  }
  return out;
}

namespace {

std::string hex_colour(Rgb c) {
  char buf[8];
  std::snprintf(buf, sizeof buf, "#%02x%02x%02x", c.r, c.g, c.b);
  return buf;
}

// JSON inside a <script> element holds no '<' at all: "</script", "<!--" and "<script" in a
// file name would end the element or switch the parser into its escaped states (a blank page).
// '<' only occurs in JSON strings, where \u003c reads back as the same character.
std::string script_safe(const std::string& json) {
  std::string out;
  out.reserve(json.size());
  for (char c : json) {
    if (c == '<')
      out += "\\u003c";
    else
      out += c;
  }
  return out;
}

std::string html_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

// The template with each "@NAME@" placeholder replaced, all located in the template before any
// value goes in (so a value can never be taken for a placeholder). A missing placeholder means
// the embedded template and this code disagree.
std::string fill_template(std::string_view page,
                          const std::vector<std::pair<std::string, std::string_view>>& values) {
  std::vector<std::tuple<size_t, size_t, std::string_view>> spots;  // offset, length, value
  for (const auto& [name, value] : values) {
    const std::string key = "@" + name + "@";
    size_t at = page.find(key);
    if (at == std::string_view::npos) fail("viewer", "page template lacks the placeholder " + key);
    spots.emplace_back(at, key.size(), value);
  }
  std::sort(spots.begin(), spots.end());
  std::string out;
  size_t done = 0;
  for (const auto& [at, length, value] : spots) {
    out.append(page.substr(done, at - done));
    out.append(value);
    done = at + length;
  }
  out.append(page.substr(done));
  return out;
}

}  // namespace

std::string viewer_html(const std::vector<Motion>& motions, const ViewerOptions& options) {
  if (motions.empty()) fail("view", "nothing to show");
  for (const auto& m : motions) m.validate(m.label);
  const Motion& reference = motions.front();
  const SceneStyle style;

  double floor_z = 1e30;
  for (const auto& m : motions) floor_z = std::min(floor_z, floor_height(m));
  CameraPath path = follow_camera(reference, floor_z, 16.0 / 9.0);
  std::vector<float> follow;
  for (const auto& t : path.targets) follow.insert(follow.end(), {float(t.x), float(t.y), float(t.z)});
  Vec3 view = path.eyes[0] - path.targets[0];
  double distance = std::sqrt(dot(view, view));
  Vec3 facing = facing_direction(reference);
  Vec3 left = cross({0, 0, 1}, facing);

  nlohmann::json data;
  data["fps"] = reference.fps;
  data["frames"] = reference.num_frames();
  data["floor"] = floor_z;
  data["fov"] = path.fov_y_deg;
  data["distance"] = distance;
  data["azimuth"] = std::atan2(view.y, view.x);
  data["elevation"] = std::asin(std::clamp(view.z / distance, -1.0, 1.0));
  data["follow"] = base64_encode(follow.data(), follow.size() * sizeof(float));
  data["side_offset"] = {left.x, left.y, 0.0};  // one metre between bodies side by side
  data["layout"] = options.layout == Layout::kSide ? "side" : "overlay";
  data["bone_radius"] = style.bone_radius;
  data["joint_radius"] = style.joint_radius;
  data["head_radius"] = style.head_radius;
  data["tracks"] = nlohmann::json::array();
  for (size_t i = 0; i < motions.size(); ++i) {
    const Motion& m = motions[i];
    nlohmann::json t;
    t["label"] = m.label;
    t["colour"] = hex_colour(motion_colour(i));
    t["parents"] = m.parents;
    t["sides"] = m.sides.empty() ? std::vector<int>(m.num_joints(), 0) : m.sides;
    t["tracked"] = m.tracked;
    t["head"] = m.head;
    t["frames"] = m.num_frames();
    t["fps"] = m.fps;
    t["positions"] = base64_encode(m.joints.data_ptr<float>(), m.joints.numel() * sizeof(float));
    data["tracks"].push_back(t);
  }

  // A file name that is no UTF-8 shows with U+FFFD where its bytes are not, rather than fail.
  const std::string json = script_safe(data.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
  const std::string title = html_escape(options.title);
  return fill_template(assets::text(assets::viewer_html, assets::viewer_html_size),
                       {{"SAGE_TITLE", title},
                        {"SAGE_DATA", json},
                        {"SAGE_THREE_JS", assets::text(assets::three_js, assets::three_js_size)}});
}

void write_viewer(const std::string& path, const std::vector<Motion>& motions, const ViewerOptions& options) {
  const std::string ext = extension_of(path);
  if (ext != ".html" && ext != ".htm")
    fail(path, "unsupported output format '" + ext + "' (expected .html: the page plays in a browser)");
  write_file_atomic(path, viewer_html(motions, options));
}

}  // namespace sage::render
