#pragma once
// Binary glTF 2.0 (.glb) of a skeletal motion, the path to Unity, Unreal, Godot, Blender and the
// web: one node per joint (named, parented, rest translations = the skeleton's offsets), a skin
// over them with a simple body mesh (a box around every bone, rigidly bound to the bone's
// parent joint, flat normals), and one animation: every joint's local rotation and the root's
// translation per frame, linear interpolation. Units metres; the world as given (the caller
// turns it y-up, glTF's convention). No LibTorch: io/gltf.h takes tensors, the tracker bodies.
#include <array>
#include <string>
#include <vector>

namespace sage::format {

struct GltfMotion {
  // The skeleton: J joints, parents[j] < j (the root first, its parent -1), offsets[j] the rest
  // translation from the parent (the root's: its rest position), metres.
  std::vector<std::string> names;
  std::vector<int> parents;
  std::vector<std::array<double, 3>> offsets;
  // T frames: local rotations as quaternions (x, y, z, w), frame-major (T*J), and the root
  // joint's world position (T).
  std::vector<std::array<double, 4>> rotations;
  std::vector<std::array<double, 3>> root_positions;
  double fps = 60;
};

// Atomic; fails naming `path` on a motion that does not fit (sizes, parents, fps, non-finite).
void write_glb(const std::string& path, const GltfMotion& motion);

}  // namespace sage::format
