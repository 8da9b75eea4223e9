#include "render/scene.h"

#include <algorithm>
#include <cmath>

#include "sage/error.h"

namespace sage::render {

namespace {

constexpr double kPi = 3.14159265358979323846;
const Vec3 kUp{0, 0, 1};

double norm(Vec3 v) { return std::sqrt(dot(v, v)); }
Vec3 normalized(Vec3 v, Vec3 fallback) {
  double n = norm(v);
  return n > 1e-9 ? v * (1.0 / n) : fallback;
}

Vec3 joint_at(const float* data, int num_joints, int frame, int joint) {
  const float* p = data + (static_cast<size_t>(frame) * num_joints + joint) * 3;
  return {p[0], p[1], p[2]};
}

int root_joint(const Motion& m) {
  for (int j = 0; j < int(m.parents.size()); ++j)
    if (m.parents[j] < 0) return j;
  return 0;
}

const float* joint_data(const Motion& m) { return m.joints.data_ptr<float>(); }

}  // namespace

// ---------------------------------------------------------------------------------------------
// Camera

Camera::Camera(Vec3 eye, Vec3 target, double fov_y_deg, int width, int height) : eye_(eye) {
  forward_ = normalized(target - eye, {0, 1, 0});
  right_ = normalized(cross(forward_, kUp), {1, 0, 0});
  up_ = cross(right_, forward_);
  focal_ = (height / 2.0) / std::tan(fov_y_deg * kPi / 360.0);
  cx_ = width / 2.0;
  cy_ = height / 2.0;
}

Camera::Projected Camera::project(Vec3 p) const {
  Vec3 v = p - eye_;
  Projected out;
  out.depth = dot(v, forward_);
  out.visible = out.depth > kNear;
  double d = std::max(out.depth, kNear);
  out.x = cx_ + focal_ * dot(v, right_) / d;
  out.y = cy_ - focal_ * dot(v, up_) / d;
  return out;
}

Camera CameraPath::at(int frame, int width, int height) const {
  size_t i = std::min<size_t>(std::max(frame, 0), eyes.size() - 1);
  return Camera(eyes[i], targets[i], fov_y_deg, width, height);
}

double floor_height(const Motion& motion) { return motion.joints.select(2, 2).min().item<double>(); }

Vec3 facing_direction(const Motion& m) {
  const int T = m.num_frames(), J = m.num_joints();
  const float* data = joint_data(m);
  // The body's left (mean of its left joints minus mean of its right joints) crossed with up.
  Vec3 left{0, 0, 0};
  for (int t = 0; t < T && !m.sides.empty(); ++t) {
    Vec3 l{0, 0, 0}, r{0, 0, 0};
    int nl = 0, nr = 0;
    for (int j = 0; j < J; ++j) {
      if (m.sides[j] > 0) l = l + joint_at(data, J, t, j), ++nl;
      if (m.sides[j] < 0) r = r + joint_at(data, J, t, j), ++nr;
    }
    if (nl && nr) left = left + (l * (1.0 / nl) - r * (1.0 / nr));
  }
  left.z = 0;
  return normalized(cross(left, kUp), normalized(Vec3{0.5, -1, 0}, {0, -1, 0}));
}

CameraPath follow_camera(const Motion& reference, double floor_z, double aspect) {
  const int T = reference.num_frames(), J = reference.num_joints();
  const float* data = joint_data(reference);
  const int root = root_joint(reference);

  // Body height: a high percentile of the per-frame vertical extent (robust to crouching).
  std::vector<double> extents(T);
  for (int t = 0; t < T; ++t) {
    double lo = 1e30, hi = -1e30;
    for (int j = 0; j < J; ++j) {
      double z = joint_at(data, J, t, j).z;
      lo = std::min(lo, z), hi = std::max(hi, z);
    }
    extents[t] = hi - lo;
  }
  std::nth_element(extents.begin(), extents.begin() + (T * 9) / 10, extents.end());
  double height = std::clamp(extents[(T * 9) / 10], 0.5, 3.0);
  if (reference.head >= 0) height += 0.15;  // the head sphere rises above the head joint

  Vec3 forward = facing_direction(reference);
  // A three-quarter view: 35 degrees around from straight ahead, slightly from above.
  const double azimuth = 35 * kPi / 180, elevation = 12 * kPi / 180;
  Vec3 side = cross(kUp, forward);
  Vec3 bearing = forward * std::cos(azimuth) + side * std::sin(azimuth);

  CameraPath path;
  const double half_fov = path.fov_y_deg * kPi / 360.0;
  double needed_height = 1.35 * height, needed_width = 1.15 * height;
  double distance = std::max(needed_height / (2 * std::tan(half_fov)),
                             needed_width / (2 * std::tan(half_fov) * std::max(aspect, 0.2)));

  // Smoothed root: a centred moving average over about one second.
  const int half_window = std::max(1, static_cast<int>(std::lround(reference.fps / 2)));
  std::vector<double> sum_x(T + 1, 0), sum_y(T + 1, 0);
  for (int t = 0; t < T; ++t) {
    Vec3 p = joint_at(data, J, t, root);
    sum_x[t + 1] = sum_x[t] + p.x;
    sum_y[t + 1] = sum_y[t] + p.y;
  }
  const double target_z = floor_z + 0.5 * height;
  for (int t = 0; t < T; ++t) {
    int a = std::max(0, t - half_window), b = std::min(T, t + half_window + 1);
    Vec3 target{(sum_x[b] - sum_x[a]) / (b - a), (sum_y[b] - sum_y[a]) / (b - a), target_z};
    Vec3 eye = target + bearing * (distance * std::cos(elevation)) + kUp * (distance * std::sin(elevation));
    path.targets.push_back(target);
    path.eyes.push_back(eye);
  }
  return path;
}

// ---------------------------------------------------------------------------------------------
// Scene

namespace {

// Clips the segment to the half-space in front of the near plane; false when nothing is left.
bool clip_to_near(const Camera& cam, Vec3& a, Vec3& b) {
  double da = cam.project(a).depth - 2 * Camera::kNear, db = cam.project(b).depth - 2 * Camera::kNear;
  if (da <= 0 && db <= 0) return false;
  if (da < 0) a = a + (b - a) * (da / (da - db));
  if (db < 0) b = b + (a - b) * (db / (db - da));
  return true;
}

void draw_grid(Image& img, const Camera& cam, Vec3 centre, double floor_z, const SceneStyle& s) {
  const double extent = s.grid_radius;
  const int lines = static_cast<int>(extent / s.grid_step);
  double cx = std::round(centre.x / s.grid_step) * s.grid_step;
  double cy = std::round(centre.y / s.grid_step) * s.grid_step;
  // Short pieces so that each fades by its own distance from the centre.
  const int pieces = 2 * lines;
  for (int axis = 0; axis < 2; ++axis)
    for (int i = -lines; i <= lines; ++i) {
      bool major = (std::lround((axis ? cy : cx) / s.grid_step) + i) % 2 == 0;
      for (int k = 0; k < pieces; ++k) {
        double u0 = -extent + 2 * extent * k / pieces, u1 = u0 + 2 * extent / pieces;
        double v = i * s.grid_step;
        Vec3 a = axis ? Vec3{cx + u0, cy + v, floor_z} : Vec3{cx + v, cy + u0, floor_z};
        Vec3 b = axis ? Vec3{cx + u1, cy + v, floor_z} : Vec3{cx + v, cy + u1, floor_z};
        Vec3 mid = (a + b) * 0.5 - Vec3{centre.x, centre.y, floor_z};
        double fade = std::clamp(1.0 - std::sqrt(dot(mid, mid)) / extent, 0.0, 1.0);
        if (fade <= 0 || !clip_to_near(cam, a, b)) continue;
        auto pa = cam.project(a), pb = cam.project(b);
        draw_line(img, pa.x, pa.y, pb.x, pb.y, major ? 1.3 : 0.9, s.grid, fade * (major ? 0.8 : 0.5));
      }
    }
}

double pixel_radius(const Camera& cam, double depth, double metres) {
  return std::clamp(cam.focal_pixels() * metres / std::max(depth, Camera::kNear), 1.0, 60.0);
}

Vec3 head_centre(const Motion& m, const float* data, int t, double head_radius) {
  const int J = m.num_joints();
  Vec3 head = joint_at(data, J, t, m.head);
  int parent = m.parents[m.head];
  Vec3 dir = parent >= 0 ? normalized(head - joint_at(data, J, t, parent), kUp) : kUp;
  return head + dir * (0.6 * head_radius);
}

void draw_shadows(Image& img, const Camera& cam, const std::vector<DrawnMotion>& motions, double floor_z,
                  const SceneStyle& s) {
  // Drawn black on white first and multiplied in once, so overlapping bones do not darken twice.
  Image mask(img.width(), img.height(), {255, 255, 255});
  auto on_floor = [&](Vec3 p) { return cam.project({p.x, p.y, floor_z}); };
  for (const auto& dm : motions) {
    const Motion& m = *dm.motion;
    const float* data = joint_data(m);
    const int J = m.num_joints(), t = std::clamp(dm.frame, 0, m.num_frames() - 1);
    for (int j = 0; j < J; ++j) {
      auto pj = on_floor(joint_at(data, J, t, j));
      if (!pj.visible) continue;
      double r = pixel_radius(cam, pj.depth, s.bone_radius * 1.3);
      if (m.parents[j] >= 0) {
        auto pp = on_floor(joint_at(data, J, t, m.parents[j]));
        if (pp.visible) draw_line(mask, pj.x, pj.y, pp.x, pp.y, 2 * r, {0, 0, 0});
      }
      fill_disc(mask, pj.x, pj.y, r * 1.2, {0, 0, 0});
    }
    if (m.head >= 0) {
      auto ph = on_floor(head_centre(m, data, t, s.head_radius));
      if (ph.visible) fill_disc(mask, ph.x, ph.y, pixel_radius(cam, ph.depth, s.head_radius), {0, 0, 0});
    }
  }
  for (int y = 0; y < img.height(); ++y)
    for (int x = 0; x < img.width(); ++x) {
      double shade = s.shadow_strength * (1.0 - mask.at(x, y).r / 255.0);
      if (shade > 0) img.blend(x, y, {0, 0, 0}, shade);
    }
}

struct Primitive {
  enum Kind { kBone, kJoint, kHead } kind;
  double depth;
  double x0, y0, x1, y1, radius;
  Rgb colour;
};

Rgb side_colour(Rgb base, int side) {
  if (side > 0) return mix(base, {255, 255, 255}, 0.30);
  if (side < 0) return mix(base, {0, 0, 0}, 0.12);
  return base;
}

void collect_primitives(const Camera& cam, const DrawnMotion& dm, const SceneStyle& s,
                        std::vector<Primitive>& out) {
  const Motion& m = *dm.motion;
  const float* data = joint_data(m);
  const int J = m.num_joints(), t = std::clamp(dm.frame, 0, m.num_frames() - 1);
  auto side_of = [&](int j) { return m.sides.empty() ? 0 : m.sides[j]; };
  for (int j = 0; j < J; ++j) {
    auto pj = cam.project(joint_at(data, J, t, j));
    if (!pj.visible) continue;
    Rgb c = side_colour(dm.colour, side_of(j));
    int p = m.parents[j];
    auto pp = p >= 0 ? cam.project(joint_at(data, J, t, p)) : Camera::Projected();
    if (pp.visible) {
      double depth = 0.5 * (pj.depth + pp.depth);
      // A bone takes its child's side, so the pelvis-to-hip bones already show left and right.
      out.push_back(
          {Primitive::kBone, depth, pp.x, pp.y, pj.x, pj.y, pixel_radius(cam, depth, s.bone_radius), c});
    }
    out.push_back({Primitive::kJoint, pj.depth, pj.x, pj.y, pj.x, pj.y,
                   pixel_radius(cam, pj.depth, s.joint_radius), c});
  }
  if (m.head >= 0) {
    auto ph = cam.project(head_centre(m, data, t, s.head_radius));
    if (ph.visible)
      out.push_back({Primitive::kHead, ph.depth, ph.x, ph.y, ph.x, ph.y,
                     pixel_radius(cam, ph.depth, s.head_radius), dm.colour});
  }
}

void draw_primitive(Image& img, const Primitive& p) {
  Rgb outline = mix(p.colour, {0, 0, 0}, 0.45);
  Rgb highlight = mix(p.colour, {255, 255, 255}, 0.45);
  switch (p.kind) {
    case Primitive::kBone:
      draw_line(img, p.x0, p.y0, p.x1, p.y1, 2 * p.radius + 2, outline);
      draw_line(img, p.x0, p.y0, p.x1, p.y1, 2 * p.radius, p.colour);
      draw_line(img, p.x0, p.y0, p.x1, p.y1, 0.6 * p.radius, highlight, 0.55);
      break;
    case Primitive::kJoint:
      fill_disc(img, p.x0, p.y0, p.radius + 1, outline);
      fill_disc(img, p.x0, p.y0, p.radius, p.colour);
      break;
    case Primitive::kHead:
      fill_disc(img, p.x0, p.y0, p.radius + 1, outline);
      fill_disc(img, p.x0, p.y0, p.radius, p.colour);
      // A soft highlight up and to the left gives the sphere some volume.
      fill_disc(img, p.x0 - 0.3 * p.radius, p.y0 - 0.3 * p.radius, 0.45 * p.radius, highlight, 0.5);
      break;
  }
}

}  // namespace

void draw_scene(Image& img, const Camera& camera, const std::vector<DrawnMotion>& motions, double floor_z,
                const SceneStyle& style, const Motion* markers_from, int markers_frame) {
  fill_vertical_gradient(img, style.sky_top, style.sky_bottom);
  Vec3 centre{0, 0, floor_z};
  if (!motions.empty()) {
    const Motion& m = *motions.front().motion;
    int t = std::clamp(motions.front().frame, 0, m.num_frames() - 1);
    centre = joint_at(joint_data(m), m.num_joints(), t, root_joint(m));
  }
  draw_grid(img, camera, centre, floor_z, style);
  draw_shadows(img, camera, motions, floor_z, style);

  std::vector<Primitive> prims;
  for (const auto& dm : motions) collect_primitives(camera, dm, style, prims);
  // Painter's order, far to near; the stable sort keeps a bone before its joint at equal depth.
  std::stable_sort(prims.begin(), prims.end(),
                   [](const Primitive& a, const Primitive& b) { return a.depth > b.depth; });
  for (const auto& p : prims) draw_primitive(img, p);

  if (markers_from) {
    const Motion& m = *markers_from;
    const int t = std::clamp(markers_frame, 0, m.num_frames() - 1);
    for (int j : m.tracked) {
      auto pj = camera.project(joint_at(joint_data(m), m.num_joints(), t, j));
      if (!pj.visible) continue;
      double r = std::max(7.0, 2.2 * pixel_radius(camera, pj.depth, style.joint_radius));
      draw_ring(img, pj.x, pj.y, r, 4.0, {255, 255, 255}, 0.85);
      draw_ring(img, pj.x, pj.y, r, 2.2, style.marker);
    }
  }
}

}  // namespace sage::render
