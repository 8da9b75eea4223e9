#pragma once
// Tracked poses of someone standing still with the hands swinging a little (AMASS frame):
// enough motion for the tracker to work on, no file to read.
#include <array>
#include <cmath>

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

}  // namespace sage::test
