#pragma once
// The T-pose (engine/t_pose.h) on tensors: what every writer of skeletons and rotations uses.
#include <ATen/ATen.h>

#include "engine/t_pose.h"
#include "geometry/skeleton.h"

namespace sage::geo {

struct TPoseMotion {
  Skeleton skeleton;           // the T-pose: offsets C_parent o_j, float64
  at::Tensor local_rotations;  // (T,22,3,3) float64, relative to the T-pose
  engine::TPose pose;          // its frames C_j and folded joints
};

// `local_rotations` (T,22,3,3) relative to the rest of `skeleton` (the 22-joint SMPL body),
// re-expressed in its T-pose. Fails naming `where` for another skeleton or shape.
TPoseMotion to_t_pose(const Skeleton& skeleton, const at::Tensor& local_rotations,
                      const char* where = "T-pose");

// What a motion file keeps of a T-pose beside its skeleton: the frames C_j (22,3,3) float64 and
// the folded joints' indices (n,) int64 (engine::kModelFramesKey, engine::kFoldedJointsKey).
at::Tensor frames_tensor(const engine::TPose& pose);
at::Tensor folded_joints_tensor(const engine::TPose& pose);
// The T-pose back from those (its body left SMPL's parents and zero offsets); fails naming
// `where` for other shapes or values.
engine::TPose t_pose_from(const at::Tensor& frames, const at::Tensor& folded_joints,
                          const std::string& where);

// Rotations (..,22,3,3) relative to a T-pose back to its model's rest.
at::Tensor from_t_pose(const engine::TPose& pose, const at::Tensor& local_rotations);

// World positions (..,22,3) of the model's body made the T-pose skeleton's (folded joints midway
// between parent and child).
at::Tensor place_folded_joints(const engine::TPose& pose, const at::Tensor& positions);

}  // namespace sage::geo
