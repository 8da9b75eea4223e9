#pragma once
// Drawing skeletons in 3D: a perspective camera in a z-up world, a camera path that follows the
// body, and one frame of the scene (sky, ground grid with soft shadows, depth-sorted bones and
// joints, tracked points marked on top).
#include <string>
#include <vector>

#include "render/motion.h"
#include "render/raster.h"

namespace sage::render {

struct Vec3 {
  double x = 0, y = 0, z = 0;
};
inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator*(Vec3 a, double s) { return {a.x * s, a.y * s, a.z * s}; }
inline double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(Vec3 a, Vec3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}

class Camera {
 public:
  // Looks from `eye` at `target` with z up; vertical field of view in degrees.
  Camera(Vec3 eye, Vec3 target, double fov_y_deg, int width, int height);
  struct Projected {
    double x = 0, y = 0;   // pixel coordinates (x right, y down; pixel centres at +0.5)
    double depth = 0;      // distance along the viewing direction
    bool visible = false;  // in front of the near plane
  };
  Projected project(Vec3 p) const;
  double focal_pixels() const { return focal_; }
  Vec3 eye() const { return eye_; }
  static constexpr double kNear = 0.05;

 private:
  Vec3 eye_, forward_, right_, up_;
  double focal_, cx_, cy_;
};

// Where the camera looks from and at for every frame: it follows the root of `reference`
// (smoothed over about a second, so steps do not shake it) at a fixed bearing in front of the
// body, far enough for the whole body to fit a viewport of the given aspect.
struct CameraPath {
  std::vector<Vec3> eyes, targets;
  double fov_y_deg = 40;
  Camera at(int frame, int width, int height) const;
};
// The way the body faces on average (unit, horizontal), from its left and right joints; a fixed
// default when it has none.
Vec3 facing_direction(const Motion& motion);

CameraPath follow_camera(const Motion& reference, double floor_z, double aspect);

// The lowest point of the motion (the ground it stands on).
double floor_height(const Motion& motion);

struct SceneStyle {
  Rgb sky_top{246, 246, 246}, sky_bottom{222, 222, 222};
  Rgb grid{150, 150, 150};
  Rgb marker{30, 160, 70};
  double bone_radius = 0.026;  // metres
  double joint_radius = 0.032;
  double head_radius = 0.10;
  double grid_step = 0.5;    // metres between grid lines
  double grid_radius = 6.0;  // metres around the body the grid fades out over
  double shadow_strength = 0.22;
};

struct DrawnMotion {
  const Motion* motion = nullptr;
  Rgb colour;
  int frame = 0;  // within the motion's own frames
};

// Draws the motions into `img`, whose size must match the camera's; the tracked points of
// `markers_from` at `markers_frame` (if given) are ringed on top.
void draw_scene(Image& img, const Camera& camera, const std::vector<DrawnMotion>& motions, double floor_z,
                const SceneStyle& style, const Motion* markers_from = nullptr, int markers_frame = 0);

}  // namespace sage::render
