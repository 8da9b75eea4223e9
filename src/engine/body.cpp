#include "engine/body.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <map>

#include "format/npy_format.h"
#include "engine/t_pose.h"
#include "format/zip.h"
#include "sage/error.h"

namespace sage::engine {
namespace {

Body body_from_offsets(const std::vector<double>& offsets, const std::string& where) {
  Body body;
  for (int j = 0; j < smpl::kNumJoints; ++j)
    for (int k = 0; k < 3; ++k) {
      const double v = offsets[size_t(j * 3 + k)];
      if (!std::isfinite(v)) fail(where, "joint " + std::to_string(j) + " offset is not finite");
      body.offsets[size_t(j)][size_t(k)] = v;
    }
  return body;
}

std::string shape_of(const format::NpyArray& a) {
  return format::npy_dtype_name(a) + " of shape " + format::npy_shape_text(a.shape);
}

}  // namespace

std::optional<Body> body_from_model_meta(const std::string& meta_json, const std::string& where) {
  auto meta = nlohmann::json::parse(meta_json, nullptr, false);
  if (meta.is_discarded() || !meta.is_object() || !meta.contains("skeleton_offsets")) return std::nullopt;
  const std::string field = where + "[meta.skeleton_offsets]";
  std::vector<double> flat;
  for (const auto& row : meta["skeleton_offsets"])
    for (const auto& v : row) {
      if (!v.is_number()) fail(field, "expected numbers");
      flat.push_back(v.get<double>());
    }
  if (flat.size() != size_t(smpl::kNumJoints) * 3) fail(field, "expected 22x3 numbers");
  return body_from_offsets(flat, field);
}

Body read_body(const std::string& path) {
  format::ZipReader zip(path);
  std::map<std::string, format::NpyArray> arrays;
  auto array = [&](const std::string& key) -> const format::NpyArray* {
    auto it = arrays.find(key);
    if (it != arrays.end()) return &it->second;
    if (!zip.contains(key + ".npy")) return nullptr;
    return &(arrays[key] = format::parse_npy_array(zip.read(key + ".npy"), path + "[" + key + "]"));
  };
  auto numbers = [&](const std::string& key, const std::vector<int64_t>& shape) {
    const format::NpyArray* a = array(key);
    const std::string where = path + "[" + key + "]";
    bool ok = a && !a->is_string() && a->shape.size() == shape.size();
    for (size_t i = 0; ok && i < shape.size(); ++i) ok = shape[i] < 0 || a->shape[i] == shape[i];
    if (!ok)
      fail(where, "expected a numeric array of shape " + format::npy_shape_text(shape) + ", got " +
                      (a ? shape_of(*a) : std::string("nothing")));
    return std::make_pair(format::npy_float64(*a, where), a->shape);
  };
  const int J = smpl::kNumJoints;
  if (array("skeleton_offsets")) {
    const auto parents = numbers("skeleton_parents", {J}).first;
    for (int j = 0; j < J; ++j)
      if (parents[size_t(j)] != smpl::kParents[size_t(j)])
        fail(path + "[skeleton_parents]",
             "joint " + std::to_string(j) + " has parent " + std::to_string(int64_t(parents[size_t(j)])) +
                 ", SMPL's body has " + std::to_string(smpl::kParents[size_t(j)]));
    Body body = body_from_offsets(numbers("skeleton_offsets", {J, 3}).first, path + "[skeleton_offsets]");
    if (!array(kModelFramesKey)) return body;
    // A motion the project wrote: its offsets are the T-pose's; the model's body is had back.
    const auto values = numbers(kModelFramesKey, {J, 3, 3}).first;
    if (!std::all_of(values.begin(), values.end(),
                     [](double v) { return std::isfinite(v) && std::fabs(v) <= 1 + 1e-6; }))
      fail(path + "[" + kModelFramesKey + "]", "expected rotation matrices (finite, entries in [-1, 1])");
    TPose pose;
    pose.body = body;
    for (int j = 0; j < J; ++j) std::copy_n(values.begin() + j * 9, 9, pose.frames[size_t(j)].begin());
    if (array(kFoldedJointsKey))
      for (const double j : numbers(kFoldedJointsKey, {-1}).first) {
        if (!(j >= 1 && j < J) || j != std::floor(j))
          fail(path + "[" + kFoldedJointsKey + "]",
               "expected joint indices in [1, 21], got " + std::to_string(j));
        pose.folded[size_t(j)] = true;
      }
    return body_from_t_pose(pose);
  }
  if (!array("J_regressor") || !array("v_template"))
    fail(path,
         "expected skeleton_parents and skeleton_offsets (a prepared sequence or an "
         "exported motion) or an SMPL body model (J_regressor, v_template)");
  const auto [vertices, vertex_shape] = numbers("v_template", {-1, 3});
  const int64_t V = vertex_shape[0];
  const auto [regressor, regressor_shape] = numbers("J_regressor", {-1, V});
  if (regressor_shape[0] < J)
    fail(path + "[J_regressor]",
         "has " + std::to_string(regressor_shape[0]) + " joints, expected at least 22");
  if (array("kintree_table")) {  // row 0: the parents (any value for the root)
    const auto [tree, tree_shape] = numbers("kintree_table", {2, -1});
    if (tree_shape[1] < J) fail(path + "[kintree_table]", "has fewer than 22 joints");
    for (int j = 1; j < J; ++j)
      if (std::lround(tree[size_t(j)]) != smpl::kParents[size_t(j)])
        fail(path + "[kintree_table]", "joint " + std::to_string(j) + " has parent " +
                                           std::to_string(std::lround(tree[size_t(j)])) +
                                           ", SMPL's body has " + std::to_string(smpl::kParents[size_t(j)]));
  }
  // Rest joints J_regressor v_template, then each joint's offset from its parent.
  std::vector<double> joints(size_t(J * 3), 0.0), offsets(size_t(J * 3));
  for (int j = 0; j < J; ++j)
    for (int64_t v = 0; v < V; ++v)
      for (int k = 0; k < 3; ++k)
        joints[size_t(j * 3 + k)] += regressor[size_t(j * V + v)] * vertices[size_t(v * 3 + k)];
  for (int j = 0; j < J; ++j)
    for (int k = 0; k < 3; ++k) {
      const int p = smpl::kParents[size_t(j)];
      offsets[size_t(j * 3 + k)] = joints[size_t(j * 3 + k)] - (p < 0 ? 0.0 : joints[size_t(p * 3 + k)]);
    }
  return body_from_offsets(offsets, path + "[J_regressor]");
}

Body in_smpl_rest(const Body& body) {
  const double pitch = kRestFootPitchDegrees * kPi / 180;
  const Vec3 foot_direction{0, -std::sin(pitch), std::cos(pitch)};
  const TPose pose = t_pose(body);
  const double limit = std::cos(kSmplRestDegrees * kPi / 180);
  bool in_rest = true;
  for (int j = 0; j < 22; ++j) {
    if (j == 7 || j == 8) {  // the ankles (and the feet after them): their T-pose frame levels
      const Vec3& foot = body.offsets[size_t(j + 3)];  // the foot, which the rest pitches
      in_rest &= norm(foot) < kTiny || dot(foot, foot_direction) >= limit * norm(foot);
    } else if (j != smpl::kLeftToe && j != smpl::kRightToe) {
      const Mat3& c = pose.frames[size_t(j)];  // its angle's cosine is (trace - 1) / 2
      in_rest &= (c[0] + c[4] + c[8] - 1) / 2 >= limit;
    }
  }
  if (in_rest) return body;
  Body rest = pose.body;
  for (const int foot : {smpl::kLeftToe, smpl::kRightToe})
    rest.offsets[size_t(foot)] = scale(foot_direction, norm(rest.offsets[size_t(foot)]));
  return rest;
}

Body default_smpl_rest_body() {
  Body body;
  body.offsets = {{
      {0.0, -0.21, 0.03},                                     // pelvis: its rest position
      {0.0647, -0.09, 0.0},      {-0.0647, -0.09, 0.0},       // hips
      {0.0, 0.0893, 0.0},                                     // spine1
      {0.0, -0.3907, 0.0},       {0.0, -0.3907, 0.0},         // knees
      {0.0, 0.0449, 0.0},                                     // spine2
      {0.0, -0.4097, 0.0},       {0.0, -0.4097, 0.0},         // ankles
      {0.0, 0.0449, 0.0},                                     // spine3
      {0.0, -0.0755, 0.0900},    {0.0, -0.0755, 0.0900},      // feet
      {0.0, 0.1637, 0.0},                                     // neck
      {0.0498, 0.1299, -0.0024}, {-0.0498, 0.1299, -0.0024},  // collars
      {0.0, 0.0645, 0.0},                                     // head
      {0.0535, 0.0, 0.0},        {-0.0535, 0.0, 0.0},         // shoulders
      {0.2432, 0.0, 0.0},        {-0.2432, 0.0, 0.0},         // elbows
      {0.2228, 0.0, 0.0},        {-0.2228, 0.0, 0.0},         // wrists
  }};
  return body;
}

}  // namespace sage::engine
