#pragma once
// The glTF writer (format/gltf.h) for tensors: a skeleton and its motion as the evaluation holds
// them.
#include <ATen/ATen.h>

#include <string>

#include "geometry/skeleton.h"

namespace sage::io {

// local_rotations (T,J,3,3), root_positions (T,3) = world position of the root joint, `fps`
// frames per second. Atomic.
void write_glb(const std::string& path, const geo::Skeleton& skeleton, const at::Tensor& local_rotations,
               const at::Tensor& root_positions, double fps);

}  // namespace sage::io
