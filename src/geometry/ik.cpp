#include "geometry/ik.h"

#include "sage/error.h"

namespace sage::geo {

Body body_of(const Skeleton& skeleton, const char* where) {
  skeleton.validate(where);
  if (skeleton.num_joints() != smpl::kNumJoints)
    fail(where, "the tracked-point lock needs the 22-joint SMPL body, got " +
                    std::to_string(skeleton.num_joints()) + " joints");
  Body body;
  auto offsets = skeleton.offsets.to(at::kCPU, at::kDouble).contiguous();
  const double* o = offsets.data_ptr<double>();
  for (int j = 0; j < smpl::kNumJoints; ++j) {
    if (skeleton.parents[j] != smpl::kParents[j])
      fail(where, "joint " + std::to_string(j) + " has parent " + std::to_string(skeleton.parents[j]) +
                      ", expected SMPL's " + std::to_string(smpl::kParents[j]));
    body.parents[j] = skeleton.parents[j];
    body.offsets[j] = {o[j * 3], o[j * 3 + 1], o[j * 3 + 2]};
  }
  return body;
}

at::Tensor offsets_tensor(const Body& body) {
  std::vector<double> flat;
  for (const Vec3& o : body.offsets) flat.insert(flat.end(), o.begin(), o.end());
  return at::tensor(flat, at::kDouble).view({smpl::kNumJoints, 3});
}

namespace {

std::string shape(const at::Tensor& t) { return t.defined() ? c10::str(t.sizes()) : std::string("none"); }

// The frame count of local rotations (T,22,3,3); fails naming `where` for any other shape.
int64_t require_local_rotations(const at::Tensor& local_rotations, const char* where) {
  if (!local_rotations.defined() || local_rotations.dim() != 4 ||
      local_rotations.size(1) != smpl::kNumJoints || local_rotations.size(2) != 3 ||
      local_rotations.size(3) != 3)
    fail(where, "expected local rotations (T,22,3,3), got " + shape(local_rotations));
  return local_rotations.size(0);
}

}  // namespace

at::Tensor lock_to_tracked_points(const Skeleton& skeleton, const at::Tensor& local_rotations,
                                  const at::Tensor& tracked_rotations, const at::Tensor& tracked_positions,
                                  const IkOptions& options) {
  const Body body = body_of(skeleton, "tracked-point lock");
  const int64_t T = require_local_rotations(local_rotations, "tracked-point lock");
  if (!tracked_rotations.defined() || tracked_rotations.sizes() != at::IntArrayRef({T, 3, 3, 3}))
    fail("tracked-point lock",
         "expected tracked rotations (" + std::to_string(T) + ",3,3,3), got " + shape(tracked_rotations));
  if (!tracked_positions.defined() || tracked_positions.sizes() != at::IntArrayRef({T, 3, 3}))
    fail("tracked-point lock",
         "expected tracked positions (" + std::to_string(T) + ",3,3), got " + shape(tracked_positions));
  at::Tensor out = local_rotations.to(at::kCPU, at::kDouble).contiguous().clone();
  auto rotations = tracked_rotations.to(at::kCPU, at::kDouble).contiguous();
  auto positions = tracked_positions.to(at::kCPU, at::kDouble).contiguous();
  Mat3* local = reinterpret_cast<Mat3*>(out.data_ptr<double>());
  const double* R = rotations.data_ptr<double>();
  const double* P = positions.data_ptr<double>();
  for (int64_t t = 0; t < T; ++t) {
    const TrackedFrame frame = tracked_frame(R + t * 27, P + t * 9);
    Mat3* frame_local = local + t * smpl::kNumJoints;
    std::array<Mat3, 22> before;
    std::copy(frame_local, frame_local + 22, before.begin());
    lock_frame(body, frame, frame_local, options);
    // Non-finite targets (or a body) leave the frame as the network made it.
    if (!engine::all_finite(frame_local, 22)) std::copy(before.begin(), before.end(), frame_local);
  }
  return out;
}

at::Tensor lock_feet(const Skeleton& skeleton, const at::Tensor& local_rotations,
                     const at::Tensor& head_positions, const engine::FootLockOptions& options) {
  const Body body = body_of(skeleton, "foot lock");
  const int64_t T = require_local_rotations(local_rotations, "foot lock");
  if (!head_positions.defined() || head_positions.sizes() != at::IntArrayRef({T, 3}))
    fail("foot lock", "expected head positions (" + std::to_string(T) + ",3), got " + shape(head_positions));
  at::Tensor out = local_rotations.to(at::kCPU, at::kDouble).contiguous().clone();
  auto heads = head_positions.to(at::kCPU, at::kDouble).contiguous();
  Mat3* local = reinterpret_cast<Mat3*>(out.data_ptr<double>());
  const double* H = heads.data_ptr<double>();
  engine::FootLock lock(body, options);
  engine::Posed posed;
  for (int64_t t = 0; t < T; ++t) {
    Mat3* frame_local = local + t * smpl::kNumJoints;
    std::array<Mat3, 22> before;
    std::copy(frame_local, frame_local + 22, before.begin());
    engine::place_by_head(body, frame_local, {H[3 * t], H[3 * t + 1], H[3 * t + 2]}, posed);
    lock.apply(frame_local, posed);
    if (!engine::all_finite(frame_local, 22)) std::copy(before.begin(), before.end(), frame_local);
  }
  return out;
}

}  // namespace sage::geo
