#include "data/features.h"

#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::data {

namespace {

void check_shapes(const at::Tensor& rotations, const at::Tensor& positions) {
  auto shape = [](const at::Tensor& t) { return t.defined() ? c10::str(t.sizes()) : std::string("none"); };
  if (!rotations.defined() || rotations.dim() != 4 || rotations.size(1) != kSparseJoints ||
      rotations.size(2) != 3 || rotations.size(3) != 3)
    fail("sparse_features", "expected rotations of shape (T,3,3,3), got " + shape(rotations));
  if (!positions.defined() || positions.dim() != 3 || positions.size(0) != rotations.size(0) ||
      positions.size(1) != kSparseJoints || positions.size(2) != 3)
    fail("sparse_features", "expected positions of shape (" + std::to_string(rotations.size(0)) +
                                ",3,3), got " + shape(positions));
}

}  // namespace

at::Tensor sparse_features(const at::Tensor& rotations, const at::Tensor& positions) {
  check_shapes(rotations, positions);
  const int64_t T = rotations.size(0);
  auto pos = positions.to(rotations.dtype());
  auto rot6d = geo::matrix_to_6d(rotations).reshape({T, 18});
  auto drot6d = geo::matrix_to_6d(geo::rotation_change(rotations)).reshape({T, 18});
  auto dpos = at::zeros_like(pos);
  if (T > 1) dpos.narrow(0, 1, T - 1).copy_(pos.narrow(0, 1, T - 1) - pos.narrow(0, 0, T - 1));
  return at::cat({rot6d, drot6d, pos.reshape({T, 9}), dpos.reshape({T, 9})}, 1);
}

at::Tensor sparse_features(const at::Tensor& rotations, const at::Tensor& positions,
                           const at::Tensor& previous_rotations, const at::Tensor& previous_positions) {
  check_shapes(rotations, positions);
  if (!previous_rotations.defined() || previous_rotations.sizes() != at::IntArrayRef({3, 3, 3}) ||
      !previous_positions.defined() || previous_positions.sizes() != at::IntArrayRef({3, 3}))
    fail("sparse_features", "expected the previous frame as rotations (3,3,3) and positions (3,3)");
  auto all_rotations = at::cat({previous_rotations.to(rotations.dtype()).unsqueeze(0), rotations});
  auto all_positions =
      at::cat({previous_positions.to(rotations.dtype()).unsqueeze(0), positions.to(rotations.dtype())});
  return sparse_features(all_rotations, all_positions).narrow(0, 1, rotations.size(0));
}

at::Tensor sparse_to_joint_major(const at::Tensor& features) {
  if (!features.defined() || features.dim() < 1 || features.size(-1) == 0 ||
      features.size(-1) % kSparseFeaturesPerJoint != 0)
    fail("sparse_to_joint_major", "expected (...,S*18) features");
  const int64_t joints = features.size(-1) / kSparseFeaturesPerJoint;
  auto lead = features.sizes().slice(0, features.dim() - 1).vec();
  auto part = [&](int64_t start, int64_t width) {
    auto shape = lead;
    shape.insert(shape.end(), {joints, width});
    return features.narrow(-1, start * joints, joints * width).reshape(shape);
  };
  return at::cat({part(0, 6), part(6, 6), part(12, 3), part(15, 3)}, -1);
}

at::Tensor sparse_to_feature_major(const at::Tensor& joint_major) {
  if (!joint_major.defined() || joint_major.dim() < 2 || joint_major.size(-1) != kSparseFeaturesPerJoint)
    fail("sparse_to_feature_major", "expected (...,S,18) features");
  auto lead = joint_major.sizes().slice(0, joint_major.dim() - 2).vec();
  auto part = [&](int64_t start, int64_t width) {
    auto shape = lead;
    shape.push_back(joint_major.size(-2) * width);
    return joint_major.narrow(-1, start, width).reshape(shape);
  };
  return at::cat({part(0, 6), part(6, 6), part(12, 3), part(15, 3)}, -1);
}

at::Tensor rigid_transforms(const at::Tensor& rotations, const at::Tensor& positions) {
  if (!rotations.defined() || rotations.dim() != 3 || rotations.size(1) != 3 || rotations.size(2) != 3 ||
      !positions.defined() || positions.dim() != 2 || positions.size(0) != rotations.size(0) ||
      positions.size(1) != 3)
    fail("rigid_transforms", "expected rotations (T,3,3) and positions (T,3)");
  const int64_t T = rotations.size(0);
  auto M = at::zeros({T, 4, 4}, rotations.options());
  M.narrow(1, 0, 3).narrow(2, 0, 3).copy_(rotations);
  M.narrow(1, 0, 3).select(2, 3).copy_(positions);
  M.select(1, 3).select(1, 3).fill_(1.0);
  return M;
}

}  // namespace sage::data
