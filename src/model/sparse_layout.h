#pragma once
// The two layouts of the sparse input (SAGE.md section 2), for S observed joints:
//   feature-major (files, AvatarPoser/AGRoL): (..., S*18) = [rot S*6 | drot S*6 | p S*3 | dp S*3]
//   joint-major (networks):                   (..., S, 18) = per joint [rot 6, drot 6, p 3, dp 3]
// Header-only so that data loading can use it without linking the model library.
#include <ATen/ATen.h>

namespace sage::model {

inline at::Tensor sparse_to_joint_major(const at::Tensor& feature_major) {
  const int64_t width = feature_major.size(-1);
  TORCH_CHECK(width % 18 == 0, "sparse input: expected a multiple of 18 features, got ", width);
  const int64_t s = width / 18;
  std::vector<int64_t> shape(feature_major.sizes().begin(), feature_major.sizes().end() - 1);
  auto block = [&](int64_t start, int64_t per_joint) {
    std::vector<int64_t> view = shape;
    view.push_back(s);
    view.push_back(per_joint);
    return feature_major.narrow(-1, start, s * per_joint).reshape(view);
  };
  return at::cat({block(0, 6), block(6 * s, 6), block(12 * s, 3), block(15 * s, 3)}, -1);
}

inline at::Tensor sparse_to_feature_major(const at::Tensor& joint_major) {
  TORCH_CHECK(joint_major.dim() >= 2 && joint_major.size(-1) == 18,
              "sparse input: expected (..., S, 18), got ", joint_major.sizes());
  auto part = [&](int64_t start, int64_t length) {
    return joint_major.narrow(-1, start, length).flatten(-2);
  };
  return at::cat({part(0, 6), part(6, 6), part(12, 3), part(15, 3)}, -1);
}

}  // namespace sage::model
