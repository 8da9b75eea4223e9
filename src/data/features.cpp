#include "data/features.h"

#include <algorithm>
#include <vector>

#include "engine/stream.h"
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
  const at::Tensor R = rotations.to(at::kCPU, at::kDouble).contiguous();
  const at::Tensor p = positions.to(at::kCPU, at::kDouble).contiguous();
  // Frame by frame through the engine's rule (engine::sparse_frame), float64.
  std::vector<engine::Mat3> frame_rotations(size_t(T) * kSparseJoints);
  std::vector<engine::Vec3> frame_positions(frame_rotations.size());
  std::copy_n(R.data_ptr<double>(), R.numel(), frame_rotations.data()->data());
  std::copy_n(p.data_ptr<double>(), p.numel(), frame_positions.data()->data());
  at::Tensor joint_major = at::empty({T, kSparseJoints, kSparseFeaturesPerJoint}, at::kDouble);
  for (int64_t t = 0; t < T; ++t)
    engine::sparse_frame(&frame_rotations[size_t(t * kSparseJoints)],
                         &frame_positions[size_t(t * kSparseJoints)],
                         t > 0 ? &frame_rotations[size_t((t - 1) * kSparseJoints)] : nullptr,
                         t > 0 ? &frame_positions[size_t((t - 1) * kSparseJoints)] : nullptr,
                         joint_major.data_ptr<double>() + t * kSparseFeatures);
  return sparse_to_feature_major(joint_major).to(rotations.options());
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
