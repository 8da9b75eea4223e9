#include "io/body_model.h"

#include <cmath>

#include "io/npy.h"
#include "format/zip.h"
#include "sage/error.h"

namespace sage::io {

namespace {

// `where` names the file and key: "motion.npz[poses]".
void require_finite(const at::Tensor& t, const std::string& where) {
  if (t.numel() == 0 || t.isfinite().all().item<bool>()) return;
  int64_t first = at::nonzero(t.isfinite().logical_not().reshape(-1))[0][0].item<int64_t>();
  std::string place = t.dim() >= 2 ? "frame " + std::to_string(first / (t.numel() / t.size(0)))
                                   : "element " + std::to_string(first);
  fail(where, "contains NaN or infinite values (first at " + place + ")");
}

// Parents from kintree_table (2,J): row 0 parent ids, row 1 joint ids. The root's parent is
// stored as -1 or as an unsigned sentinel (4294967295 from a uint32 table); both become -1.
std::vector<int> parents_from_kintree(const at::Tensor& table, int64_t num_joints, const std::string& where) {
  const std::string key_where = where + "[kintree_table]";
  at::Tensor t = table.to(at::kLong);
  std::vector<int> parents(num_joints, -2);
  int roots = 0;
  for (int64_t k = 0; k < num_joints; ++k) {
    int64_t parent = t[0][k].item<int64_t>(), child = t[1][k].item<int64_t>();
    if (child < 0 || child >= num_joints || parents[child] != -2)
      fail(key_where, "column " + std::to_string(k) + ": joint id " + std::to_string(child) +
                          " is out of range or repeated");
    if (parent < 0 || parent >= num_joints) {
      parent = -1;
      ++roots;
    } else if (parent >= child) {
      fail(key_where, "joint " + std::to_string(child) + " has parent " + std::to_string(parent) +
                          " (parents must come before their children)");
    }
    parents[child] = int(parent);
  }
  if (roots != 1 || parents[0] != -1)
    fail(key_where, "expected exactly one root, joint 0 (found " + std::to_string(roots) + ")");
  return parents;
}

}  // namespace

BodyModel load_body_model(const std::string& path, const at::Tensor& betas) {
  const std::vector<std::string> required = {"v_template", "shapedirs", "J_regressor", "kintree_table"};
  NpzArchive npz = read_npz(path, required);
  for (const auto& key : required)
    if (!npz_has(npz, key)) {
      std::string keys;  // the file's own entries, not just those read
      const format::ZipReader zip(path);
      for (std::string name : zip.names()) {
        if (name.size() > 4 && name.compare(name.size() - 4, 4, ".npy") == 0) name.resize(name.size() - 4);
        keys += (keys.empty() ? "" : ", ") + name;
      }
      fail(path + "[" + key + "]", "missing key: not an SMPL/SMPL-H body model (the file has: " +
                                       (keys.empty() ? "no arrays" : keys) + ")");
    }
  BodyModel model;
  model.where = path;
  at::Tensor v_template = npz_float_array(npz, "v_template", path, {-1, 3});
  const int64_t num_vertices = v_template.size(0);
  if (num_vertices == 0) fail(path + "[v_template]", "has no vertices");
  at::Tensor regressor = npz_float_array(npz, "J_regressor", path, {-1, num_vertices});
  const int64_t num_joints = regressor.size(0);
  if (num_joints == 0) fail(path + "[J_regressor]", "has no joints");
  at::Tensor shapedirs = npz_float_array(npz, "shapedirs", path, {num_vertices, 3, -1});
  at::Tensor kintree = npz_float_array(npz, "kintree_table", path, {2, num_joints});
  require_finite(v_template, path + "[v_template]");
  require_finite(regressor, path + "[J_regressor]");
  require_finite(shapedirs, path + "[shapedirs]");

  at::Tensor vertices = v_template;
  if (betas.defined()) {
    at::Tensor b = betas.detach().to(at::kCPU, at::kDouble).reshape(-1);
    if (b.size(0) > shapedirs.size(2))
      fail(path, "got " + std::to_string(b.size(0)) + " betas, the model has " +
                     std::to_string(shapedirs.size(2)) + " shape components");
    require_finite(b, path + " (betas given)");
    // Fewer betas than components: the remaining ones are zero (the usual SMPL convention).
    vertices = v_template + at::matmul(shapedirs.narrow(2, 0, b.size(0)), b);
  }
  model.rest_joints = at::matmul(regressor, vertices);
  model.parents = parents_from_kintree(at::round(kintree), num_joints, path);
  model.num_vertices = int(num_vertices);
  model.num_betas = int(shapedirs.size(2));
  return model;
}

geo::Skeleton BodyModel::body_skeleton() const {
  using geo::smpl::kNumJoints;
  if (int(parents.size()) < kNumJoints)
    fail(where, "the body model has " + std::to_string(parents.size()) + " joints, expected at least " +
                    std::to_string(kNumJoints));
  for (int j = 0; j < kNumJoints; ++j)
    if (parents[j] != geo::smpl::kParents[j])
      fail(where, "joint " + std::to_string(j) + " has parent " + std::to_string(parents[j]) +
                      ", SMPL's body has " + std::to_string(geo::smpl::kParents[j]));
  return geo::smpl::skeleton_from_rest_joints(rest_joints.narrow(0, 0, kNumJoints));
}

AmassMotion load_amass(const std::string& path) {
  NpzArchive npz =
      read_npz(path, {"poses", "trans", "betas", "gender", "mocap_framerate", "mocap_frame_rate"});
  AmassMotion motion;
  motion.where = path;
  constexpr int64_t kMinPoseWidth = 66;  // 22 body joints x 3 (axis-angle)
  motion.poses = npz_float_array(npz, "poses", path, {-1, -1});
  const int64_t frames = motion.poses.size(0);
  if (frames == 0 || motion.poses.size(1) < kMinPoseWidth || motion.poses.size(1) % 3 != 0)
    fail(path + "[poses]", "expected shape (T, 3*J) with T >= 1 and at least " +
                               std::to_string(kMinPoseWidth) + " columns, got " +
                               npy_describe(npz.at("poses")));
  motion.trans = npz_float_array(npz, "trans", path, {frames, 3});
  if (npz_has(npz, "betas"))
    motion.betas = npz_float_array(npz, "betas", path, {-1});
  else
    motion.betas = at::zeros({0}, at::kDouble);
  if (npz_has(npz, "gender")) motion.gender = npz_string(npz, "gender", path);
  require_finite(motion.poses, path + "[poses]");
  require_finite(motion.trans, path + "[trans]");
  require_finite(motion.betas, path + "[betas]");

  // Older AMASS releases say mocap_framerate, newer ones mocap_frame_rate.
  std::string rate_key = npz_has(npz, "mocap_framerate") ? "mocap_framerate" : "mocap_frame_rate";
  if (!npz_has(npz, rate_key))
    fail(path + "[mocap_framerate]", "missing key (neither mocap_framerate nor mocap_frame_rate is present)");
  const NpyValue& rate = npz.at(rate_key);
  if (rate.is_string() || rate.tensor.numel() != 1)
    fail(path + "[" + rate_key + "]", "expected a number, got " + npy_describe(rate));
  motion.fps = rate.tensor.to(at::kDouble).item<double>();
  if (!std::isfinite(motion.fps) || motion.fps <= 0)
    fail(path + "[" + rate_key + "]", "expected a positive frame rate, got " + std::to_string(motion.fps));
  return motion;
}

}  // namespace sage::io
