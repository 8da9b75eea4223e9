#pragma once
// Small synthetic bodies shared by the evaluation tests.
#include <ATen/ATen.h>
#include <ATen/CPUGeneratorImpl.h>

#include "geometry/skeleton.h"

namespace sage::test {

// A plausible SMPL-like T-pose (y-up, metres, facing +z): left side at +x as in SMPL.
inline at::Tensor smpl_like_rest_joints() {
  const double joints[22][3] = {
      {0, 0.93, 0},      {0.06, 0.84, 0},    {-0.06, 0.84, 0},    {0, 1.04, 0},         {0.10, 0.46, 0},
      {-0.10, 0.46, 0},  {0, 1.17, 0},       {0.09, 0.06, -0.02}, {-0.09, 0.06, -0.02}, {0, 1.22, 0},
      {0.11, 0.0, 0.10}, {-0.11, 0.0, 0.10}, {0, 1.44, 0},        {0.08, 1.35, 0},      {-0.08, 1.35, 0},
      {0, 1.53, 0.03},   {0.18, 1.38, 0},    {-0.18, 1.38, 0},    {0.44, 1.37, 0},      {-0.44, 1.37, 0},
      {0.69, 1.37, 0},   {-0.69, 1.37, 0}};
  auto t = at::empty({22, 3}, at::kDouble);
  for (int j = 0; j < 22; ++j)
    for (int k = 0; k < 3; ++k) t[j][k] = joints[j][k];
  return t;
}

inline geo::Skeleton smpl_like_skeleton() {
  return geo::smpl::skeleton_from_rest_joints(smpl_like_rest_joints());
}

// Smooth random-looking local rotations (T,22,3) axis-angle, deterministic.
inline at::Tensor smooth_axis_angles(int64_t frames, double amplitude = 0.4, int64_t seed = 1) {
  auto gen = at::make_generator<at::CPUGeneratorImpl>(seed);
  auto phase = at::rand({1, 22, 3}, gen, at::kDouble) * 6.28;
  auto freq = at::rand({1, 22, 3}, gen, at::kDouble) * 3 + 0.5;
  auto t = at::arange(frames, at::kDouble).view({frames, 1, 1}) / 60.0;
  return amplitude * at::sin(freq * t + phase);
}

}  // namespace sage::test
