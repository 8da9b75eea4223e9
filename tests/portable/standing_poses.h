#pragma once
// Tracked poses of someone standing still with the hands swinging a little (AMASS frame):
// enough motion for the tracker to work on, no file to read.
#include <array>
#include <cmath>

#include "sage/sage.h"
#include "sage/tracker.h"

namespace sage::test {

inline std::array<TrackedPose, 3> standing_poses(int frame) {
  std::array<TrackedPose, 3> p;
  const float swing = float(0.05 * std::sin(frame / 10.0));
  p[0].position = {0.0f, 0.0f, 1.62f};
  p[1].position = {0.2f, 0.25f + swing, 1.1f};
  p[2].position = {-0.2f, 0.25f - swing, 1.1f};
  return p;
}

// The same poses as the C API takes them.
inline std::array<sage_pose, 3> c_poses(const std::array<TrackedPose, 3>& poses) {
  std::array<sage_pose, 3> c{};
  for (size_t d = 0; d < 3; ++d) {
    for (size_t k = 0; k < 3; ++k) c[d].position[k] = poses[d].position[k];
    for (size_t k = 0; k < 4; ++k) c[d].rotation[k] = poses[d].rotation[k];
    c[d].valid = poses[d].valid ? 1 : 0;
  }
  return c;
}

}  // namespace sage::test
