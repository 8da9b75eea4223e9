#pragma once
// Batched, differentiable forward kinematics.
#include <ATen/ATen.h>

#include "geometry/skeleton.h"

namespace sage::geo {

struct FkResult {
  at::Tensor global_rotations;  // (...,J,3,3)
  at::Tensor positions;         // (...,J,3)
};

// local_rotations (...,J,3,3); root_translation (...,3) or undefined (zero). The root joint is
// placed at root_translation + offsets[0] (SMPL convention: trans moves the rest root).
FkResult forward_kinematics(const Skeleton& skeleton, const at::Tensor& local_rotations,
                            const at::Tensor& root_translation = at::Tensor());

// The general form: per-joint local translations (...,J,3) that may change every frame (BVH
// position channels); the root's is its world position. parents[j] < j, -1 for the root.
FkResult forward_kinematics(const std::vector<int>& parents, const at::Tensor& local_rotations,
                            const at::Tensor& local_translations);

}  // namespace sage::geo
