#include "io/motion_npz.h"

#include "geometry/rotation.h"
#include "geometry/t_pose.h"
#include "sage/error.h"

namespace sage::io {

engine::TPose read_t_pose(const NpzArchive& npz, const std::string& path) {
  const std::string where = path + "[" + engine::kModelFramesKey + "]";
  const auto& value = npz_get(npz, engine::kModelFramesKey, path);
  if (value.is_string() || value.tensor.sizes() != at::IntArrayRef({geo::smpl::kNumJoints, 3, 3}))
    fail(where, "expected the T-pose frames (22,3,3), got " + npy_describe(value));
  const at::Tensor frames = value.tensor.to(at::kDouble);
  if (!at::isfinite(frames).all().item<bool>() || frames.abs().max().item<double>() > 1 + 1e-6)
    fail(where, "expected rotation matrices (finite, entries in [-1, 1])");
  at::Tensor folded;
  if (npz_has(npz, engine::kFoldedJointsKey)) {
    const auto& joints = npz_get(npz, engine::kFoldedJointsKey, path);
    if (joints.is_string())
      fail(path + "[" + engine::kFoldedJointsKey + "]",
           "expected joint indices, got " + npy_describe(joints));
    folded = joints.tensor;
  }
  return geo::t_pose_from(frames, folded, path);
}

at::Tensor poses_in_model_frames(const NpzArchive& npz, const at::Tensor& poses, const std::string& path) {
  if (!npz_has(npz, engine::kModelFramesKey)) return poses;
  const int64_t J = geo::smpl::kNumJoints;
  if (poses.dim() != 2 || poses.size(1) != J * 3)
    fail(path + "[poses]", "expected (T," + std::to_string(J * 3) + ") axis-angle beside " +
                               engine::kModelFramesKey + ", got " + c10::str(poses.sizes()));
  const int64_t T = poses.size(0);
  const at::Tensor local = geo::axis_angle_to_matrix(poses.to(at::kDouble).view({T, J, 3}));
  const engine::TPose pose = read_t_pose(npz, path);
  at::Tensor model = geo::from_t_pose(pose, local);  // a folded pair as one rotation, on the parent
  if (npz_has(npz, engine::kFoldedPosesKey)) {
    const at::Tensor joints = geo::folded_joints_tensor(pose);
    const int64_t n = joints.numel();
    const auto& value = npz_get(npz, engine::kFoldedPosesKey, path);
    if (value.is_string() || value.tensor.sizes() != at::IntArrayRef({T, n * 3}))
      fail(path + "[" + engine::kFoldedPosesKey + "]",
           "expected (" + std::to_string(T) + "," + std::to_string(n * 3) +
               ") axis-angle of the folded joints, got " + npy_describe(value));
    const at::Tensor own = geo::axis_angle_to_matrix(value.tensor.to(at::kDouble).view({T, n, 3}));
    for (int64_t i = 0; i < n; ++i) {
      const int64_t j = joints[i].item<int64_t>(), p = geo::smpl::kParents[size_t(j)];
      const at::Tensor l = own.select(1, i);
      model.select(1, p).copy_(at::matmul(model.select(1, p), l.transpose(-1, -2)));
      model.select(1, j).copy_(l);
    }
  }
  return geo::matrix_to_axis_angle(model).reshape({T, J * 3});
}

}  // namespace sage::io
