#include "geometry/fk.h"

#include "sage/error.h"

namespace sage::geo {

FkResult forward_kinematics(const std::vector<int>& parents, const at::Tensor& local_rotations,
                            const at::Tensor& local_translations) {
  const int64_t J = static_cast<int64_t>(parents.size());
  if (!local_rotations.defined() || local_rotations.dim() < 3 || local_rotations.size(-3) != J ||
      local_rotations.size(-2) != 3 || local_rotations.size(-1) != 3)
    fail("forward_kinematics",
         "expected local rotations of shape (...," + std::to_string(J) + ",3,3), got " +
             (local_rotations.defined() ? c10::str(local_rotations.sizes()) : std::string("none")));
  if (!local_translations.defined() || local_translations.dim() < 2 || local_translations.size(-2) != J ||
      local_translations.size(-1) != 3)
    fail("forward_kinematics",
         "expected local translations of shape (...," + std::to_string(J) + ",3), got " +
             (local_translations.defined() ? c10::str(local_translations.sizes()) : std::string("none")));
  for (int64_t j = 0; j < J; ++j)
    if ((j == 0) != (parents[j] < 0) || parents[j] >= j)
      fail("forward_kinematics", "parent of joint " + std::to_string(j) + " is " +
                                     std::to_string(parents[j]) + ", expected an earlier joint (root first)");
  auto translations = local_translations.to(local_rotations.dtype()).unsqueeze(-1);
  std::vector<at::Tensor> rotations(J), positions(J);
  for (int64_t j = 0; j < J; ++j) {
    auto R = local_rotations.select(-3, j);
    auto t = translations.select(-3, j);
    if (parents[j] < 0) {
      rotations[j] = R;
      positions[j] = t;
    } else {
      const auto& G = rotations[parents[j]];
      rotations[j] = at::matmul(G, R);
      positions[j] = positions[parents[j]] + at::matmul(G, t);
    }
  }
  return {at::stack(rotations, -3), at::stack(positions, -3).squeeze(-1)};
}

FkResult forward_kinematics(const Skeleton& skeleton, const at::Tensor& local_rotations,
                            const at::Tensor& root_translation) {
  skeleton.validate("forward_kinematics");
  if (!local_rotations.defined() || local_rotations.dim() < 3)
    fail("forward_kinematics", "expected local rotations of shape (...,J,3,3)");
  auto offsets = skeleton.offsets.to(local_rotations.options());
  auto leading = local_rotations.sizes().slice(0, local_rotations.dim() - 3).vec();
  auto shape = leading;
  shape.insert(shape.end(), {skeleton.num_joints(), 3});
  auto translations = offsets.expand(shape);
  if (root_translation.defined()) {
    auto expected = leading;
    expected.push_back(3);
    if (root_translation.sizes().vec() != expected)
      fail("forward_kinematics", "expected root translation of shape " + c10::str(at::IntArrayRef(expected)) +
                                     ", got " + c10::str(root_translation.sizes()));
    auto root = root_translation.to(local_rotations.options()).unsqueeze(-2);
    auto pad = at::zeros_like(translations.narrow(-2, 1, skeleton.num_joints() - 1));
    translations = translations + at::cat({root, pad}, -2);
  }
  return forward_kinematics(skeleton.parents, local_rotations, translations);
}

}  // namespace sage::geo
