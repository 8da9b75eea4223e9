#include "geometry/t_pose.h"

#include <algorithm>

#include "geometry/ik.h"
#include "sage/error.h"

namespace sage::geo {
namespace {

std::array<Mat3, 22> frames_array(const at::Tensor& frames) {
  if (!frames.defined() || frames.sizes() != at::IntArrayRef({smpl::kNumJoints, 3, 3}))
    fail("T-pose frames",
         "expected (22,3,3), got " + (frames.defined() ? c10::str(frames.sizes()) : std::string("none")));
  const at::Tensor c = frames.to(at::kCPU, at::kDouble).contiguous();
  std::array<Mat3, 22> out;
  for (size_t j = 0; j < out.size(); ++j) std::copy_n(c.data_ptr<double>() + 9 * j, 9, out[j].begin());
  return out;
}

// Applies `convert` (engine::to_t_pose or from_t_pose) to every frame of (..,22,3,3).
template <typename Convert>
at::Tensor convert_frames(const engine::TPose& pose, const at::Tensor& local_rotations, Convert convert) {
  at::Tensor out = local_rotations.to(at::kCPU, at::kDouble).contiguous().clone();
  double* data = out.data_ptr<double>();
  const int64_t frames = out.numel() / (smpl::kNumJoints * 9);
  std::array<Mat3, 22> local;
  for (int64_t t = 0; t < frames; ++t, data += smpl::kNumJoints * 9) {
    for (size_t j = 0; j < local.size(); ++j) std::copy_n(data + 9 * j, 9, local[j].begin());
    convert(pose, local.data(), local.data());
    for (size_t j = 0; j < local.size(); ++j) std::copy_n(local[j].begin(), 9, data + 9 * j);
  }
  return out;
}

void check_rotations(const at::Tensor& r, const char* where) {
  if (!r.defined() || r.dim() < 3 || r.size(-3) != smpl::kNumJoints || r.size(-2) != 3 || r.size(-1) != 3)
    fail(where, "expected local rotations (T,22,3,3), got " +
                    (r.defined() ? c10::str(r.sizes()) : std::string("none")));
}

}  // namespace

TPoseMotion to_t_pose(const Skeleton& skeleton, const at::Tensor& local_rotations, const char* where) {
  check_rotations(local_rotations, where);
  TPoseMotion out;
  out.pose = engine::t_pose(body_of(skeleton, where));
  out.skeleton = skeleton;
  out.skeleton.offsets = offsets_tensor(out.pose.body);
  out.local_rotations = convert_frames(out.pose, local_rotations, engine::to_t_pose);
  return out;
}

at::Tensor frames_tensor(const engine::TPose& pose) {
  std::vector<double> flat;
  for (const Mat3& m : pose.frames) flat.insert(flat.end(), m.begin(), m.end());
  return at::tensor(flat, at::kDouble).view({smpl::kNumJoints, 3, 3});
}

at::Tensor folded_joints_tensor(const engine::TPose& pose) {
  std::vector<int64_t> joints;
  for (int64_t j = 0; j < smpl::kNumJoints; ++j)
    if (pose.folded[size_t(j)]) joints.push_back(j);
  return at::tensor(joints, at::kLong);
}

engine::TPose t_pose_from(const at::Tensor& frames, const at::Tensor& folded_joints,
                          const std::string& where) {
  engine::TPose pose;
  pose.frames = frames_array(frames);
  if (!folded_joints.defined()) return pose;
  if (folded_joints.dim() != 1 || folded_joints.is_floating_point() || folded_joints.is_complex())
    fail(where + "[" + engine::kFoldedJointsKey + "]",
         "expected joint indices (n,) of an integer type, got " + c10::str(folded_joints.sizes()));
  const at::Tensor joints = folded_joints.to(at::kLong).contiguous();
  for (int64_t i = 0; i < joints.numel(); ++i) {
    const int64_t j = joints.data_ptr<int64_t>()[i];
    if (j < 1 || j >= smpl::kNumJoints)
      fail(where + "[" + engine::kFoldedJointsKey + "]",
           "expected joint indices in [1, 21], got " + std::to_string(j));
    pose.folded[size_t(j)] = true;
  }
  return pose;
}

at::Tensor from_t_pose(const engine::TPose& pose, const at::Tensor& local_rotations) {
  check_rotations(local_rotations, "T-pose rotations");
  return convert_frames(pose, local_rotations, engine::from_t_pose);
}

at::Tensor place_folded_joints(const engine::TPose& pose, const at::Tensor& positions) {
  if (std::none_of(pose.folded.begin(), pose.folded.end(), [](bool f) { return f; })) return positions;
  if (positions.dim() < 2 || positions.size(-2) != smpl::kNumJoints || positions.size(-1) != 3)
    fail("T-pose positions", "expected (..,22,3), got " + c10::str(positions.sizes()));
  at::Tensor out = positions.to(at::kCPU, at::kDouble).contiguous().clone();
  double* data = out.data_ptr<double>();
  std::array<Vec3, 22> frame;
  for (int64_t t = 0; t < out.numel() / (smpl::kNumJoints * 3); ++t, data += smpl::kNumJoints * 3) {
    for (size_t j = 0; j < frame.size(); ++j) std::copy_n(data + 3 * j, 3, frame[j].begin());
    engine::place_folded_joints(pose, frame.data());
    for (size_t j = 0; j < frame.size(); ++j) std::copy_n(frame[j].begin(), 3, data + 3 * j);
  }
  return out.to(positions.dtype());
}

}  // namespace sage::geo
