#include "data/sequence.h"

#include <cmath>
#include <limits>

#include "core/limits.h"
#include "data/features.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "io/npy.h"
#include "sage/error.h"

namespace sage::data {

namespace {

using geo::smpl::kNumJoints;

void require_smpl_skeleton(const geo::Skeleton& skeleton, const std::string& where) {
  skeleton.validate(where);
  if (skeleton.num_joints() != kNumJoints)
    fail(where,
         "expected a 22-joint SMPL skeleton, got " + std::to_string(skeleton.num_joints()) + " joints");
  for (int j = 0; j < kNumJoints; ++j)
    if (skeleton.parents[j] != geo::smpl::kParents[j])
      fail(where, "joint " + std::to_string(j) + " has parent " + std::to_string(skeleton.parents[j]) +
                      ", SMPL order expects " + std::to_string(geo::smpl::kParents[j]));
}

at::Tensor observed(const at::Tensor& per_joint) {
  const auto& idx = geo::smpl::kObserved;
  return per_joint.index_select(1, at::tensor(std::vector<int64_t>(idx.begin(), idx.end()), at::kLong));
}

}  // namespace

at::Tensor trans_from_root_positions(const at::Tensor& root_positions, const geo::Skeleton& skeleton) {
  return root_positions - skeleton.offsets[0].to(root_positions.dtype());
}

PreparedSequence build_sequence(const at::Tensor& local_rotations, const at::Tensor& trans,
                                const geo::Skeleton& skeleton, double fps, bool drop_first_frame) {
  const std::string where = "build_sequence";
  require_smpl_skeleton(skeleton, where);
  if (!local_rotations.defined() || local_rotations.dim() != 4 || local_rotations.size(1) != kNumJoints ||
      local_rotations.size(2) != 3 || local_rotations.size(3) != 3)
    fail(where, "expected local rotations of shape (T,22,3,3)");
  const int64_t T = local_rotations.size(0);
  if (!trans.defined() || trans.sizes() != at::IntArrayRef({T, 3}))
    fail(where, "expected root translations of shape (" + std::to_string(T) + ",3)");
  if (T < (drop_first_frame ? 2 : 1))
    fail(where, "a sequence needs at least " + std::string(drop_first_frame ? "2 frames" : "1 frame") +
                    ", got " + std::to_string(T));

  auto local = local_rotations.to(at::kDouble);
  auto root = trans.to(at::kDouble);
  auto fk = geo::forward_kinematics(skeleton, local, root);
  auto sparse = sparse_features(observed(fk.global_rotations), observed(fk.positions));

  const int64_t first = drop_first_frame ? 1 : 0, n = T - first;
  auto keep = [&](const at::Tensor& t) { return t.narrow(0, first, n); };
  local = keep(local);
  auto global = keep(fk.global_rotations);
  auto positions = keep(fk.positions);
  auto axis_angle = geo::matrix_to_axis_angle(local);

  PreparedSequence seq;
  seq.rotation_local = geo::matrix_to_6d(local).reshape({n, kNumJoints * 6}).to(at::kFloat).contiguous();
  seq.sparse = keep(sparse).to(at::kFloat).contiguous();
  seq.joints_world = positions.to(at::kFloat).contiguous();
  seq.head_transform =
      rigid_transforms(global.select(1, geo::smpl::kHead), positions.select(1, geo::smpl::kHead))
          .to(at::kFloat)
          .contiguous();
  seq.root_orient = axis_angle.select(1, 0).to(at::kFloat).contiguous();
  seq.pose_body =
      axis_angle.narrow(1, 1, kNumJoints - 1).reshape({n, (kNumJoints - 1) * 3}).to(at::kFloat).contiguous();
  seq.trans = keep(root).to(at::kFloat).contiguous();
  seq.fps = fps;
  seq.skeleton = skeleton;
  seq.skeleton.offsets = skeleton.offsets.to(at::kFloat).contiguous();
  return seq;
}

namespace {
constexpr double kMaxFps = 1000;
}  // namespace

int64_t first_bad_frame(const at::Tensor& t, double limit) {
  if (t.numel() == 0) return -1;
  const at::Tensor v = t.to(at::kDouble).reshape({t.size(0), -1});
  const at::Tensor bad = (v.isfinite().logical_not() | (v.abs() > limit)).any(1);
  if (!bad.any().item<bool>()) return -1;
  return bad.nonzero()[0][0].item<int64_t>();
}

void require_usable_sequence(const PreparedSequence& s, const std::string& where) {
  if (!std::isfinite(s.fps) || !(s.fps > 0) || s.fps > kMaxFps)
    fail(where + "[fps]", "frame rate must be in (0, 1000], got " + std::to_string(s.fps));
  const double any = std::numeric_limits<double>::infinity();
  const std::pair<const char*, std::pair<const at::Tensor*, double>> arrays[] = {
      {"rotation_local", {&s.rotation_local, any}},
      {"sparse", {&s.sparse, kMaxPositionMetres}},
      {"joints_world", {&s.joints_world, kMaxPositionMetres}},
      {"head_transform", {&s.head_transform, kMaxPositionMetres}},
      {"root_orient", {&s.root_orient, any}},
      {"pose_body", {&s.pose_body, any}},
      {"trans", {&s.trans, kMaxPositionMetres}}};
  for (const auto& [key, array] : arrays) {
    const int64_t frame = first_bad_frame(*array.first, array.second);
    if (frame >= 0)
      fail(where + "[" + key + "]", "frame " + std::to_string(frame) + " holds NaN, Inf" +
                                        (array.second < any ? " or a value beyond 1e4 m" : std::string()) +
                                        " (a sequence must be finite to train or evaluate on)");
  }
  if (first_bad_frame(s.skeleton.offsets.reshape({1, -1}), kMaxPositionMetres) >= 0)
    fail(where + "[skeleton_offsets]", "holds NaN, Inf or a bone longer than 1e4 m");
}

void write_sequence(const std::string& path, const PreparedSequence& s) {
  require_usable_sequence(s, path);
  std::map<std::string, at::Tensor> arrays = {
      {"rotation_local", s.rotation_local},
      {"sparse", s.sparse},
      {"joints_world", s.joints_world},
      {"head_transform", s.head_transform},
      {"root_orient", s.root_orient},
      {"pose_body", s.pose_body},
      {"trans", s.trans},
      {"fps", at::scalar_tensor(s.fps, at::kDouble)},
      {"skeleton_parents",
       at::tensor(std::vector<int64_t>(s.skeleton.parents.begin(), s.skeleton.parents.end()), at::kLong)},
      {"skeleton_offsets", s.skeleton.offsets.to(at::kFloat).contiguous()},
      {"fk_error", at::scalar_tensor(s.fk_error, at::kDouble)},
  };
  std::map<std::string, std::string> strings = {{"source", s.source}, {"prepare_options", s.prepare_options}};
  io::write_npz(path, arrays, strings);
}

PreparedSequence read_sequence(const std::string& path) {
  auto npz = io::read_npz(path);
  auto array = [&](const std::string& key, const std::vector<int64_t>& shape) {
    return io::npz_float_array(npz, key, path, shape);
  };
  PreparedSequence s;
  s.rotation_local = array("rotation_local", {-1, kNumJoints * 6}).to(at::kFloat);
  const int64_t T = s.rotation_local.size(0);
  s.sparse = array("sparse", {T, kSparseFeatures}).to(at::kFloat);
  s.joints_world = array("joints_world", {T, kNumJoints, 3}).to(at::kFloat);
  s.head_transform = array("head_transform", {T, 4, 4}).to(at::kFloat);
  s.root_orient = array("root_orient", {T, 3}).to(at::kFloat);
  s.pose_body = array("pose_body", {T, (kNumJoints - 1) * 3}).to(at::kFloat);
  s.trans = array("trans", {T, 3}).to(at::kFloat);
  s.fps = array("fps", {}).item<double>();
  auto parents = array("skeleton_parents", {kNumJoints});
  s.skeleton.names.assign(geo::smpl::kJointNames.begin(), geo::smpl::kJointNames.end());
  for (int j = 0; j < kNumJoints; ++j) s.skeleton.parents.push_back(int(parents[j].item<double>()));
  s.skeleton.offsets = array("skeleton_offsets", {kNumJoints, 3}).to(at::kFloat);
  require_smpl_skeleton(s.skeleton, path + "[skeleton_parents]");
  s.source = io::npz_string(npz, "source", path);
  if (io::npz_has(npz, "prepare_options")) s.prepare_options = io::npz_string(npz, "prepare_options", path);
  if (io::npz_has(npz, "fk_error")) s.fk_error = array("fk_error", {}).item<double>();
  require_usable_sequence(s, path);
  return s;
}

}  // namespace sage::data
