#pragma once
// A kinematic tree: joint names, parents (parent index < child index) and rest offsets of each
// joint from its parent (the root's offset is its rest position), plus SAGE's joint groups.
#include <ATen/ATen.h>

#include <array>
#include <string>
#include <vector>

#include "engine/smpl.h"

namespace sage::geo {

struct Skeleton {
  std::vector<std::string> names;
  std::vector<int> parents;  // -1 for the root
  at::Tensor offsets;        // (J,3) floating (the BVH reader keeps float64), metres or file units

  int num_joints() const { return static_cast<int>(parents.size()); }
  int index_of(const std::string& name) const;  // -1 when absent
  // Rest positions of the joints (sum of offsets along the chain), (J,3).
  at::Tensor rest_positions() const;
  // Checks parents are topologically ordered and sizes agree; fails with `where` in the message.
  void validate(const std::string& where) const;
};

// SMPL body (22 joints), SAGE.md section 1.
namespace smpl {
using namespace engine::smpl;  // the joints and the joint lists
// A skeleton with SMPL names/parents and the given (22,3) rest joint positions.
Skeleton skeleton_from_rest_joints(const at::Tensor& joints);
}  // namespace smpl

}  // namespace sage::geo
