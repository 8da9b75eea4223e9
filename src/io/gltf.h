#pragma once
// Binary glTF 2.0 (.glb) of a skeletal motion, the path to Unity, Unreal, Godot, Blender and the
// web: one node per joint (named, parented, rest translations = the skeleton's offsets), a skin
// over them with a simple body mesh (a box around every bone, rigidly bound to the bone's
// parent joint, flat normals), and one animation: every joint's local rotation and the root's
// translation per frame, linear interpolation. Units metres; the world as given (the caller
// turns it y-up, glTF's convention).
#include <ATen/ATen.h>

#include <string>

#include "geometry/skeleton.h"

namespace sage::io {

// local_rotations (T,J,3,3), root_positions (T,3) = world position of the root joint, `fps`
// frames per second. Atomic.
void write_glb(const std::string& path, const geo::Skeleton& skeleton,
               const at::Tensor& local_rotations, const at::Tensor& root_positions, double fps);

}  // namespace sage::io
