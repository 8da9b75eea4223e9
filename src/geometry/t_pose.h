#pragma once
// The T-pose (engine/t_pose.h) on tensors: what every writer of skeletons and rotations uses.
#include <ATen/ATen.h>

#include "engine/t_pose.h"
#include "geometry/skeleton.h"

namespace sage::geo {

struct TPoseMotion {
  Skeleton skeleton;           // the T-pose: offsets C_parent o_j, float64
  at::Tensor local_rotations;  // (T,22,3,3) float64, relative to the T-pose
  at::Tensor frames;           // (22,3,3) float64: C_j
};

// `local_rotations` (T,22,3,3) relative to the rest of `skeleton` (the 22-joint SMPL body),
// re-expressed in its T-pose. Fails naming `where` for another skeleton or shape.
TPoseMotion to_t_pose(const Skeleton& skeleton, const at::Tensor& local_rotations,
                      const char* where = "T-pose");

// Rotations (..,22,3,3) relative to a T-pose back to its model's rest, given the frames C_j
// (22,3,3) the T-pose was made with.
at::Tensor from_t_pose(const at::Tensor& frames, const at::Tensor& local_rotations);

// The model's body back from a T-pose skeleton and its frames (o_j = C_parent^T o'_j).
Skeleton skeleton_from_t_pose(const at::Tensor& frames, const Skeleton& t_pose);

}  // namespace sage::geo
