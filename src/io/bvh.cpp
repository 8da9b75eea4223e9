#include "io/bvh.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <functional>
#include <string_view>

#include "core/files.h"
#include "core/limits.h"
#include "engine/t_pose.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::io {

namespace {

// Axis (0..2) and kind of a channel name such as "Zrotation"; false when it is not one.
bool parse_channel(std::string_view name, int* axis, bool* is_rotation) {
  if (name.size() != 9) return false;
  const char a = name[0];
  if (a == 'X' || a == 'x')
    *axis = 0;
  else if (a == 'Y' || a == 'y')
    *axis = 1;
  else if (a == 'Z' || a == 'z')
    *axis = 2;
  else
    return false;
  std::string rest;
  for (char c : name.substr(1)) rest += static_cast<char>(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
  if (rest != "position" && rest != "rotation") return false;
  *is_rotation = rest == "rotation";
  return true;
}

// A token quoted for an error message: short, printable, on one line.
std::string quote(std::string_view token) {
  std::string out = "'";
  for (size_t i = 0; i < token.size() && i < 40; ++i) {
    const unsigned char c = static_cast<unsigned char>(token[i]);
    out += (c >= 32 && c < 127) ? static_cast<char>(c) : '?';
  }
  if (token.size() > 40) out += "...";
  return out + "'";
}

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v'; }

// Whitespace-separated tokens with line numbers, for error messages "file:line".
class Lexer {
 public:
  Lexer(const std::string& text, const std::string& where) : text_(text), where_(where) {}

  std::string at() const { return where_ + ":" + std::to_string(line_); }
  bool at_end() {
    skip_space();
    return pos_ >= text_.size();
  }

  std::string_view token() {
    skip_space();
    const size_t start = pos_;
    while (pos_ < text_.size() && !is_space(text_[pos_])) ++pos_;
    return std::string_view(text_).substr(start, pos_ - start);
  }

  // The next token, which must be `expected`.
  void expect(std::string_view expected) {
    auto t = token();
    if (t != expected)
      fail(at(), "expected " + quote(expected) + ", found " + (t.empty() ? "end of file" : quote(t)));
  }

  // The rest of the current line, trimmed (joint names may contain spaces).
  std::string_view rest_of_line() {
    while (pos_ < text_.size() && (text_[pos_] == ' ' || text_[pos_] == '\t')) ++pos_;
    const size_t start = pos_;
    while (pos_ < text_.size() && text_[pos_] != '\n') ++pos_;
    size_t end = pos_;
    while (end > start && is_space(text_[end - 1])) --end;
    return std::string_view(text_).substr(start, end - start);
  }

  double number(const char* what) {
    auto t = token();
    double v = 0;
    if (!parse_number(t, &v))
      fail(at(), std::string("expected ") + what + " (a finite number), found " +
                     (t.empty() ? "end of file" : quote(t)));
    return v;
  }

  long long integer(const char* what, long long max) {
    auto t = token();
    long long v = -1;
    auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
    if (t.empty() || ec != std::errc() || end != t.data() + t.size() || v < 0 || v > max)
      fail(at(), std::string("expected ") + what + " (an integer from 0 to " + std::to_string(max) +
                     "), found " + (t.empty() ? "end of file" : quote(t)));
    return v;
  }

  static bool parse_number(std::string_view t, double* v) {
    if (!t.empty() && t[0] == '+') t.remove_prefix(1);
    if (t.empty()) return false;
    auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), *v);
    return ec == std::errc() && end == t.data() + t.size() && std::isfinite(*v);
  }

  // Frame lines: one frame per line, so the line structure matters from here on.
  // Returns false at the end of the text; `tokens` gets the line's tokens.
  bool line_tokens(std::vector<std::string_view>* tokens) {
    tokens->clear();
    if (pos_ >= text_.size()) return false;
    while (pos_ < text_.size() && text_[pos_] != '\n') {
      if (is_space(text_[pos_])) {
        ++pos_;
        continue;
      }
      const size_t start = pos_;
      while (pos_ < text_.size() && !is_space(text_[pos_])) ++pos_;
      tokens->push_back(std::string_view(text_).substr(start, pos_ - start));
    }
    return true;
  }
  // Moves past the end of the current line.
  void next_line() {
    if (pos_ < text_.size() && text_[pos_] == '\n') {
      ++pos_;
      ++line_;
    }
  }

 private:
  void skip_space() {
    while (pos_ < text_.size() && is_space(text_[pos_])) {
      if (text_[pos_] == '\n') ++line_;
      ++pos_;
    }
  }

  const std::string& text_;
  const std::string& where_;
  size_t pos_ = 0;
  int line_ = 1;
};

constexpr long long kMaxChannelsPerJoint = 1 << 16;
constexpr long long kMaxFrames = 1LL << 40;
// Joints from the root to the deepest one. A human skeleton with fingers and a face is some 20
// deep; readers of the hierarchy walk parent chains, so a chain 100,000 deep cost minutes.
constexpr size_t kMaxJointDepth = 256;

// Parses "ROOT"/"JOINT" blocks iteratively (no recursion, so deep nesting cannot overflow the
// stack) into `joints`.
void parse_hierarchy(Lexer& lex, std::vector<BvhJoint>* joints) {
  lex.expect("HIERARCHY");
  lex.expect("ROOT");
  std::vector<int> open;  // joints whose '}' is pending
  std::vector<bool> has_offset;
  auto begin_joint = [&](int parent) {
    std::string name(lex.rest_of_line());
    bool brace_on_line = !name.empty() && name.back() == '{';
    if (brace_on_line) {
      name.pop_back();
      while (!name.empty() && is_space(name.back())) name.pop_back();
    }
    if (name.empty()) fail(lex.at(), "expected a joint name");
    if (open.size() >= kMaxJointDepth)
      fail(lex.at(), "joint " + quote(name) + " lies deeper than " + std::to_string(kMaxJointDepth) +
                         " joints below the root (a human skeleton is some 20 deep)");
    if (!brace_on_line) lex.expect("{");
    BvhJoint joint;
    joint.name = name;
    joint.parent = parent;
    joints->push_back(joint);
    has_offset.push_back(false);
    open.push_back(static_cast<int>(joints->size()) - 1);
  };
  auto read_offset = [&](double* out) {
    for (int k = 0; k < 3; ++k) out[k] = lex.number("an OFFSET value");
  };
  begin_joint(-1);
  while (!open.empty()) {
    const int j = open.back();
    BvhJoint& joint = (*joints)[j];
    auto t = lex.token();
    if (t == "OFFSET") {
      if (has_offset[j]) fail(lex.at(), "second OFFSET in joint " + quote(joint.name));
      read_offset(joint.offset);
      has_offset[j] = true;
    } else if (t == "CHANNELS") {
      if (!joint.channels.empty()) fail(lex.at(), "second CHANNELS in joint " + quote(joint.name));
      const long long n = lex.integer("a channel count", kMaxChannelsPerJoint);
      for (long long c = 0; c < n; ++c) {
        auto name = lex.token();
        int axis;
        bool rotation;
        if (!parse_channel(name, &axis, &rotation))
          fail(lex.at(), "expected a channel name (Xposition ... Zrotation) in joint " + quote(joint.name) +
                             ", found " + (name.empty() ? "end of file" : quote(name)));
        joint.channels.emplace_back(name);
      }
    } else if (t == "JOINT") {
      begin_joint(j);
    } else if (t == "End") {
      lex.expect("Site");
      lex.expect("{");
      if (joint.has_end_site) fail(lex.at(), "second End Site in joint " + quote(joint.name));
      lex.expect("OFFSET");
      read_offset(joint.end_site);
      joint.has_end_site = true;
      lex.expect("}");
    } else if (t == "}") {
      if (!has_offset[j]) fail(lex.at(), "joint " + quote(joint.name) + " has no OFFSET");
      open.pop_back();
    } else {
      fail(lex.at(), "expected OFFSET, CHANNELS, JOINT, End Site or '}' in joint " + quote(joint.name) +
                         ", found " + (t.empty() ? "end of file" : quote(t)));
    }
  }
}

// Column of each joint's first channel in a frame line.
std::vector<int64_t> channel_starts(const std::vector<BvhJoint>& joints) {
  std::vector<int64_t> starts;
  int64_t c = 0;
  for (const auto& j : joints) {
    starts.push_back(c);
    c += static_cast<int64_t>(j.channels.size());
  }
  return starts;
}

std::string format_number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.10g", v == 0 ? 0.0 : v);  // no "-0"
  return buf;
}

}  // namespace

int BvhMotion::num_channels() const {
  int n = 0;
  for (const auto& j : joints) n += static_cast<int>(j.channels.size());
  return n;
}

BvhMotion parse_bvh(const std::string& text, const std::string& where) {
  Lexer lex(text, where);
  BvhMotion motion;
  parse_hierarchy(lex, &motion.joints);
  const int64_t num_channels = motion.num_channels();
  if (num_channels == 0) fail(lex.at(), "the hierarchy declares no channels");

  auto t = lex.token();
  if (t != "MOTION")
    fail(lex.at(), "expected MOTION after the hierarchy, found " + (t.empty() ? "end of file" : quote(t)));
  t = lex.token();
  if (t == "Frames")
    lex.expect(":");
  else if (t != "Frames:")
    fail(lex.at(), "expected 'Frames:', found " + (t.empty() ? "end of file" : quote(t)));
  const long long declared_frames = lex.integer("the frame count", kMaxFrames);
  if (uint64_t(declared_frames) > kMaxBvhValues / uint64_t(num_channels))
    fail(lex.at(), "Frames: " + std::to_string(declared_frames) + " x " + std::to_string(num_channels) +
                       " channels is more than the " + std::to_string(kMaxBvhValues) +
                       " values any motion of this project holds");
  lex.expect("Frame");
  t = lex.token();
  if (t == "Time")
    lex.expect(":");
  else if (t != "Time:")
    fail(lex.at(), "expected 'Frame Time:', found " + (t.empty() ? "end of file" : quote(t)));
  motion.frame_time = lex.number("the frame time in seconds");
  // 1000 fps to 1 fps: every capture rate there is; outside it the file is damaged.
  if (!(motion.frame_time >= 1e-3 - 1e-12 && motion.frame_time <= 1))
    fail(lex.at(),
         "frame time must be 0.001 to 1 s (1000 to 1 fps), found " + format_number(motion.frame_time));
  std::vector<std::string_view> tokens;
  lex.line_tokens(&tokens);
  if (!tokens.empty()) fail(lex.at(), "unexpected " + quote(tokens[0]) + " after the frame time");
  lex.next_line();

  std::vector<double> values;
  // Each value takes at least two characters: a short file claiming many frames allocates
  // only what its text can hold.
  values.reserve(std::min(size_t(declared_frames) * size_t(num_channels), text.size() / 2));
  int64_t frames = 0;
  while (lex.line_tokens(&tokens)) {
    if (!tokens.empty()) {
      if (static_cast<int64_t>(tokens.size()) != num_channels)
        fail(lex.at(), "expected " + std::to_string(num_channels) + " values (one per channel), found " +
                           std::to_string(tokens.size()));
      if (frames >= declared_frames)
        fail(lex.at(), "more frame lines than the declared Frames: " + std::to_string(declared_frames));
      for (auto tok : tokens) {
        double v;
        if (!Lexer::parse_number(tok, &v)) fail(lex.at(), "expected a finite number, found " + quote(tok));
        values.push_back(v);
      }
      ++frames;
    }
    lex.next_line();
  }
  if (frames != declared_frames)
    fail(lex.at(), "Frames: declares " + std::to_string(declared_frames) + " frames but the file has " +
                       std::to_string(frames) + " (truncated?)");
  motion.channels = frames == 0 ? at::zeros({0, num_channels}, at::kDouble)
                                : at::from_blob(values.data(), {frames, num_channels}, at::kDouble).clone();
  return motion;
}

BvhMotion read_bvh(const std::string& path) { return parse_bvh(read_file(path), path); }

at::Tensor BvhMotion::local_rotations() const {
  const int64_t T = num_frames();
  const auto starts = channel_starts(joints);
  std::vector<at::Tensor> rotations;
  for (size_t j = 0; j < joints.size(); ++j) {
    std::string order;
    std::vector<int64_t> columns;
    for (size_t c = 0; c < joints[j].channels.size(); ++c) {
      int axis;
      bool rotation;
      if (parse_channel(joints[j].channels[c], &axis, &rotation) && rotation) {
        order += "XYZ"[axis];
        columns.push_back(starts[j] + static_cast<int64_t>(c));
      }
    }
    if (columns.empty()) {
      rotations.push_back(at::eye(3, at::kDouble).expand({T, 3, 3}));
    } else {
      auto angles = channels.index_select(1, at::tensor(columns, at::kLong));
      rotations.push_back(geo::euler_to_matrix(angles, order));
    }
  }
  return at::stack(rotations, 1);
}

at::Tensor BvhMotion::local_translations() const {
  const int64_t T = num_frames();
  const auto starts = channel_starts(joints);
  std::vector<at::Tensor> translations;
  for (size_t j = 0; j < joints.size(); ++j) {
    std::vector<at::Tensor> xyz;
    for (int k = 0; k < 3; ++k) xyz.push_back(at::full({T}, joints[j].offset[k], at::kDouble));
    for (size_t c = 0; c < joints[j].channels.size(); ++c) {
      int axis;
      bool rotation;
      if (parse_channel(joints[j].channels[c], &axis, &rotation) && !rotation)
        xyz[axis] = channels.select(1, starts[j] + static_cast<int64_t>(c));
    }
    translations.push_back(at::stack(xyz, -1));
  }
  return at::stack(translations, 1);
}

geo::Skeleton BvhMotion::skeleton() const {
  geo::Skeleton s;
  std::vector<double> offsets;
  for (const auto& j : joints) {
    s.names.push_back(j.name);
    s.parents.push_back(j.parent);
    offsets.insert(offsets.end(), j.offset, j.offset + 3);
  }
  s.offsets = at::tensor(offsets, at::kDouble).view({-1, 3});
  return s;
}

at::Tensor BvhMotion::joint_positions() const {
  std::vector<int> parents;
  for (const auto& j : joints) parents.push_back(j.parent);
  return geo::forward_kinematics(parents, local_rotations(), local_translations()).positions;
}

void write_bvh(const std::string& path, const geo::Skeleton& skeleton, const at::Tensor& local_rotations,
               const at::Tensor& root_positions, double fps, const std::string& order) {
  skeleton.validate(path);
  const int64_t J = skeleton.num_joints();
  if (!local_rotations.defined() || local_rotations.dim() != 4 || local_rotations.size(1) != J ||
      local_rotations.size(2) != 3 || local_rotations.size(3) != 3)
    fail(path, "expected local rotations of shape (T," + std::to_string(J) + ",3,3), got " +
                   (local_rotations.defined() ? c10::str(local_rotations.sizes()) : std::string("none")));
  const int64_t T = local_rotations.size(0);
  if (!root_positions.defined() || root_positions.dim() != 2 || root_positions.size(0) != T ||
      root_positions.size(1) != 3)
    fail(path, "expected root positions of shape (" + std::to_string(T) + ",3), got " +
                   (root_positions.defined() ? c10::str(root_positions.sizes()) : std::string("none")));
  if (!(fps > 0) || !std::isfinite(fps)) fail(path, "frame rate must be positive, got " + format_number(fps));
  for (const auto& name : skeleton.names)
    if (name.empty() || name.find_first_of("{}\r\n") != std::string::npos)
      fail(path, "joint name " + quote(name) + " cannot be written to a BVH file");

  // Euler angles validate `order` too.
  auto angles = geo::matrix_to_euler(local_rotations.detach().to(at::kCPU, at::kDouble), order).contiguous();
  auto root = root_positions.detach().to(at::kCPU, at::kDouble).contiguous();
  auto offsets = skeleton.offsets.detach().to(at::kCPU, at::kDouble).contiguous();
  if (!at::isfinite(angles).all().item<bool>() || !at::isfinite(root).all().item<bool>())
    fail(path, "rotations or root positions are not finite");

  std::vector<std::vector<int>> children(J);
  for (int64_t j = 1; j < J; ++j) children[skeleton.parents[j]].push_back(static_cast<int>(j));
  std::string rotation_channels;
  for (char c : order)
    rotation_channels += std::string(" ") + char(std::toupper(static_cast<unsigned char>(c))) + "rotation";

  std::string out = "HIERARCHY\n";
  std::vector<int> file_order;  // joints depth-first, as they appear in the file
  const double* off = offsets.data_ptr<double>();
  std::function<void(int, int)> write_joint = [&](int j, int depth) {
    const std::string pad(depth, '\t');
    out += pad + (j == 0 ? "ROOT " : "JOINT ") + skeleton.names[j] + "\n" + pad + "{\n";
    out += pad + "\tOFFSET " + format_number(off[3 * j]) + " " + format_number(off[3 * j + 1]) + " " +
           format_number(off[3 * j + 2]) + "\n";
    out +=
        pad + "\tCHANNELS " + (j == 0 ? "6 Xposition Yposition Zposition" : "3") + rotation_channels + "\n";
    file_order.push_back(j);
    for (int c : children[j]) write_joint(c, depth + 1);
    if (children[j].empty()) {
      const engine::Vec3 end = engine::end_site_offset({off[3 * j], off[3 * j + 1], off[3 * j + 2]});
      out += pad + "\tEnd Site\n" + pad + "\t{\n" + pad + "\t\tOFFSET " + format_number(end[0]) + " " +
             format_number(end[1]) + " " + format_number(end[2]) + "\n" + pad + "\t}\n";
    }
    out += pad + "}\n";
  };
  write_joint(0, 0);

  out += "MOTION\nFrames: " + std::to_string(T) + "\nFrame Time: " + format_number(1.0 / fps) + "\n";
  const double* a = angles.data_ptr<double>();
  const double* r = root.data_ptr<double>();
  for (int64_t t = 0; t < T; ++t) {
    std::string line =
        format_number(r[3 * t]) + " " + format_number(r[3 * t + 1]) + " " + format_number(r[3 * t + 2]);
    for (int j : file_order)
      for (int k = 0; k < 3; ++k) line += " " + format_number(a[(t * J + j) * 3 + k]);
    out += line + "\n";
  }
  write_file_atomic(path, out);
}

}  // namespace sage::io
