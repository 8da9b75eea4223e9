#include "geometry/t_pose.h"

#include <algorithm>

#include "geometry/ik.h"
#include "sage/error.h"

namespace sage::geo {
namespace {

std::array<Mat3, 22> frames_array(const at::Tensor& frames) {
  if (!frames.defined() || frames.sizes() != at::IntArrayRef({smpl::kNumJoints, 3, 3}))
    fail("T-pose frames", "expected (22,3,3), got " +
                              (frames.defined() ? c10::str(frames.sizes()) : std::string("none")));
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
  const engine::TPose pose = engine::t_pose(ik_body(skeleton, where));
  TPoseMotion out;
  out.skeleton = skeleton;
  out.skeleton.offsets = offsets_tensor(pose.body);
  out.local_rotations = convert_frames(pose, local_rotations, engine::to_t_pose);
  std::vector<double> flat;
  for (const Mat3& m : pose.frames) flat.insert(flat.end(), m.begin(), m.end());
  out.frames = at::tensor(flat, at::kDouble).view({smpl::kNumJoints, 3, 3});
  return out;
}

at::Tensor from_t_pose(const at::Tensor& frames, const at::Tensor& local_rotations) {
  check_rotations(local_rotations, "T-pose rotations");
  engine::TPose pose;
  pose.frames = frames_array(frames);
  return convert_frames(pose, local_rotations, engine::from_t_pose);
}

Skeleton skeleton_from_t_pose(const at::Tensor& frames, const Skeleton& t_pose) {
  Skeleton out = t_pose;
  out.offsets = offsets_tensor(engine::body_from_t_pose(frames_array(frames), ik_body(t_pose, "T-pose skeleton")));
  return out;
}

}  // namespace sage::geo
