#pragma once
// The tracked-point lock (engine/ik.h) on tensors: for whole sequences, and the body from a
// Skeleton.
#include <ATen/ATen.h>

#include "engine/foot_lock.h"
#include "engine/ik.h"
#include "geometry/skeleton.h"

namespace sage::geo {

using engine::Body;
using engine::IkOptions;
using engine::lock_frame;
using engine::Mat3;
using engine::tracked_frame;
using engine::TrackedFrame;
using engine::TrackedPoint;
using engine::Vec3;

// Fails naming `where` unless `skeleton` is the 22-joint SMPL tree.
Body body_of(const Skeleton& skeleton, const char* where = "ik");
// The other way: a body's offsets as a (22,3) float64 tensor.
at::Tensor offsets_tensor(const Body& body);

// Batched over frames: local rotations (T,22,3,3), tracked rotations (T,3,3,3) and positions
// (T,3,3) in the order head, left wrist, right wrist. Returns corrected local rotations
// (T,22,3,3) float64 on the CPU; a frame whose lock is not finite stays as it was.
at::Tensor lock_to_tracked_points(const Skeleton& skeleton, const at::Tensor& local_rotations,
                                  const at::Tensor& tracked_rotations, const at::Tensor& tracked_positions,
                                  const IkOptions& options = {});

// The foot lock (engine/foot_lock.h) over a sequence, in frame order from a fresh state: local
// rotations (T,22,3,3) placed by the observed head positions (T,3) on `skeleton`. Returns
// (T,22,3,3) float64 on the CPU; a frame whose lock is not finite stays as it was.
at::Tensor lock_feet(const Skeleton& skeleton, const at::Tensor& local_rotations,
                     const at::Tensor& head_positions, const engine::FootLockOptions& options = {});

}  // namespace sage::geo
