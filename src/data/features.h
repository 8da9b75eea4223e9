#pragma once
// SAGE's sparse input (SAGE.md section 2) from the world poses of the three observed joints
// (head, left wrist, right wrist), shared by dataset preparation, inference from tracker
// recordings and the streaming tracker.
//
// Per frame, in the feature-major file layout (AvatarPoser/AGRoL), 54 numbers:
//   [rot6d head, lwrist, rwrist (18) | drot6d x3 (18) | p x3 (9) | dp x3 (9)]
// with rot = global rotation R_t, drot = R_{t-1}^T R_t, p = world position, dp = p_t - p_{t-1}
// (per frame, not scaled by fps).
#include <ATen/ATen.h>

namespace sage::data {

constexpr int kSparseJoints = 3;
constexpr int kSparseFeaturesPerJoint = 18;
constexpr int kSparseFeatures = kSparseJoints * kSparseFeaturesPerJoint;  // 54

// rotations (T,3,3,3) and positions (T,3,3), joints in observed order (head, lwrist, rwrist).
// Frame 0 has no predecessor: its drot is the identity and its dp is zero (dataset preparation
// drops that frame, so every frame it keeps has true velocities). Returns (T,54), the input dtype
// and device. The rule is the engine's (engine::sparse_frame, float64), which the tracker runs
// frame by frame.
at::Tensor sparse_features(const at::Tensor& rotations, const at::Tensor& positions);

// The same with the frame before the first given explicitly, (3,3,3) and (3,3): for streaming,
// where frame t's features need frame t-1 which belonged to an earlier call.
at::Tensor sparse_features(const at::Tensor& rotations, const at::Tensor& positions,
                           const at::Tensor& previous_rotations, const at::Tensor& previous_positions);

// Feature-major (...,S*18) <-> joint-major (...,S,18) = per joint [rot, drot, p, dp], the layout
// inside the networks (S observed joints: 3 for SAGE's head and wrists).
at::Tensor sparse_to_joint_major(const at::Tensor& features);
at::Tensor sparse_to_feature_major(const at::Tensor& joint_major);

// World 4x4 transforms (T,4,4) from rotations (T,3,3) and positions (T,3): [R p; 0 0 0 1].
at::Tensor rigid_transforms(const at::Tensor& rotations, const at::Tensor& positions);

}  // namespace sage::data
