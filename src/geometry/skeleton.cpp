#include "geometry/skeleton.h"

#include "sage/error.h"

namespace sage::geo {

int Skeleton::index_of(const std::string& name) const {
  for (size_t j = 0; j < names.size(); ++j)
    if (names[j] == name) return static_cast<int>(j);
  return -1;
}

at::Tensor Skeleton::rest_positions() const {
  validate("skeleton");
  std::vector<at::Tensor> positions;
  positions.reserve(parents.size());
  for (int j = 0; j < num_joints(); ++j) {
    auto offset = offsets[j];
    positions.push_back(parents[j] < 0 ? offset : positions[parents[j]] + offset);
  }
  return at::stack(positions);
}

void Skeleton::validate(const std::string& where) const {
  const int J = num_joints();
  if (J == 0) fail(where, "skeleton has no joints");
  if (names.size() != parents.size())
    fail(where, std::to_string(names.size()) + " joint names but " + std::to_string(J) + " parents");
  if (parents[0] != -1) fail(where, "joint 0 (" + names[0] + ") must be the root (parent -1)");
  for (int j = 1; j < J; ++j)
    if (parents[j] < 0 || parents[j] >= j)
      fail(where, "joint " + std::to_string(j) + " (" + names[j] + ") has parent " +
                      std::to_string(parents[j]) + ", expected an earlier joint");
  if (!offsets.defined() || offsets.dim() != 2 || offsets.size(0) != J || offsets.size(1) != 3)
    fail(where, "offsets must have shape (" + std::to_string(J) + ",3), got " +
                    (offsets.defined() ? c10::str(offsets.sizes()) : std::string("none")));
  if (!at::isFloatingType(offsets.scalar_type())) fail(where, "offsets must be floating-point");
}

namespace smpl {

Skeleton skeleton_from_rest_joints(const at::Tensor& joints) {
  if (!joints.defined() || joints.dim() != 2 || joints.size(0) != kNumJoints || joints.size(1) != 3)
    fail("smpl rest joints",
         "expected shape (22,3), got " + (joints.defined() ? c10::str(joints.sizes()) : std::string("none")));
  Skeleton skeleton;
  skeleton.names.assign(kJointNames.begin(), kJointNames.end());
  skeleton.parents.assign(kParents.begin(), kParents.end());
  auto parent_positions =
      joints.index_select(0, at::tensor(std::vector<int64_t>(kParents.begin() + 1, kParents.end()),
                                        at::TensorOptions().dtype(at::kLong).device(joints.device())));
  skeleton.offsets =
      at::cat({joints.narrow(0, 0, 1), joints.narrow(0, 1, kNumJoints - 1) - parent_positions});
  return skeleton;
}

}  // namespace smpl

}  // namespace sage::geo
