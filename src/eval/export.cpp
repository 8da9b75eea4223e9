#include "eval/export.h"

#include <algorithm>
#include <cctype>

#include "eval/metrics.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "io/bvh.h"
#include "io/npy.h"
#include "sage/error.h"

namespace sage::eval {

namespace {

std::string lower_extension(const std::string& path) {
  auto slash = path.find_last_of('/');
  auto dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string ext = path.substr(dot);
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return std::tolower(c); });
  return ext;
}

}  // namespace

MotionFormat motion_format_for(const std::string& path) {
  const std::string ext = lower_extension(path);
  if (ext == ".npy") return MotionFormat::Npy;
  if (ext == ".npz") return MotionFormat::Npz;
  if (ext == ".bvh") return MotionFormat::Bvh;
  fail(path, "unknown output format '" + ext + "', expected .npy, .npz or .bvh");
}

PlacedMotion place_motion(const at::Tensor& rotation_6d, const at::Tensor& head_positions,
                          const geo::Skeleton& skeleton) {
  const int64_t J = skeleton.num_joints();
  if (!rotation_6d.defined() || rotation_6d.dim() != 2 || rotation_6d.size(1) != J * 6)
    fail("place_motion", "expected rotations of shape (T," + std::to_string(J * 6) + "), got " +
                             (rotation_6d.defined() ? c10::str(rotation_6d.sizes()) : "none"));
  const int64_t T = rotation_6d.size(0);
  PlacedMotion m;
  m.local_rotations = geo::sixd_to_matrix(rotation_6d.to(at::kCPU, at::kDouble).view({T, J, 6}));
  m.positions = place_by_head(skeleton, m.local_rotations, head_positions.to(at::kCPU));
  // Root at trans + offsets[0] (SMPL convention), as AMASS and the prepared sequences store it.
  m.trans = m.positions.select(1, 0) - skeleton.offsets.to(at::kDouble)[0];
  return m;
}

at::Tensor z_up_to_y_up() {
  return at::tensor({1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0}, at::kDouble).view({3, 3});
}

void write_motion(const std::string& path, const at::Tensor& rotation_6d,
                  const at::Tensor& head_positions, const geo::Skeleton& skeleton, double fps) {
  const MotionFormat format = motion_format_for(path);
  if (format == MotionFormat::Npy) {
    io::write_npy(path, rotation_6d.to(at::kCPU, at::kFloat).contiguous());
    return;
  }
  auto motion = place_motion(rotation_6d, head_positions, skeleton);
  const int64_t T = motion.local_rotations.size(0);
  if (format == MotionFormat::Npz) {
    auto poses = geo::matrix_to_axis_angle(motion.local_rotations).reshape({T, -1});
    io::write_npz(path,
                  {{"poses", poses.contiguous()},
                   {"trans", motion.trans.contiguous()},
                   {"betas", at::zeros({16}, at::kDouble)},
                   {"mocap_framerate", at::scalar_tensor(fps, at::kDouble)},
                   {"skeleton_parents", at::tensor(std::vector<int64_t>(skeleton.parents.begin(),
                                                                        skeleton.parents.end()))},
                   {"skeleton_offsets", skeleton.offsets.to(at::kDouble).contiguous()}},
                  {{"gender", "neutral"}, {"source", "sage"}});
    return;
  }
  // BVH: rotate the world so y is up. Only the root's rotation and position see the world; the
  // offsets live in the rest frame, which is SMPL's y-up T-pose already.
  auto to_y_up = z_up_to_y_up();
  auto rotations = motion.local_rotations.clone();
  rotations.select(1, 0).copy_(at::matmul(to_y_up, rotations.select(1, 0)));
  auto root = at::matmul(motion.positions.select(1, 0), to_y_up.t());
  io::write_bvh(path, skeleton, rotations, root, fps);
}

}  // namespace sage::eval
