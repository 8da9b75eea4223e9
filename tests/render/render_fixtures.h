#pragma once
// Synthetic bodies and image decoding shared by the render tests (and the CLI tests of
// `sage render` / `sage view`).
#include <ATen/ATen.h>

#include <cmath>
#include <string>

#include "data/sequence.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "../eval/eval_fixtures.h"

namespace sage::test {

// A prepared sequence of `frames` frames: the body turned z-up (+90 degrees about x, as AMASS's
// root orientation does), walking along -y with swinging limbs.
inline data::PreparedSequence walking_sequence(int64_t frames, double fps = 60) {
  auto skeleton = geo::smpl::skeleton_from_rest_joints(smpl_like_rest_joints());
  auto t = at::arange(frames, at::kDouble) / fps;
  auto aa = at::zeros({frames, 22, 3}, at::kDouble);
  auto swing = 0.5 * at::sin(2 * M_PI * t);
  aa.select(1, 1).select(1, 0).copy_(swing);  // hips swing about x
  aa.select(1, 2).select(1, 0).copy_(-swing);
  aa.select(1, 16).select(1, 2).copy_(-1.2 + 0.3 * swing);  // arms down-ish
  aa.select(1, 17).select(1, 2).copy_(1.2 + 0.3 * swing);
  auto local = geo::axis_angle_to_matrix(aa);
  auto up = geo::axis_angle_to_matrix(at::tensor({M_PI / 2, 0.0, 0.0}, at::kDouble));
  local.select(1, 0).copy_(at::matmul(up, local.select(1, 0)));
  auto root = at::zeros({frames, 3}, at::kDouble);
  root.select(1, 1).copy_(-1.2 * t);
  root.select(1, 2).fill_(0.93);
  return data::build_sequence(local, data::trans_from_root_positions(root, skeleton), skeleton, fps, false);
}

}  // namespace sage::test
