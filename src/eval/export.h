#pragma once
// Writing predicted motion, the format chosen by the output's extension:
//   .npy  (T,132) float32, the model's 6D local rotations as they come out
//   .npz  AMASS-style: poses (T,66) axis-angle (root first), trans (T,3), betas (16) zeros,
//         gender "neutral", mocap_framerate, plus the skeleton it was placed with
//   .bvh  the skeleton with the motion, converted to y-up (the BVH convention Blender's importer
//         expects by default), metres
// Placement everywhere is the evaluation's (SAGE.md section 7): FK with the root at its rest
// position, then the body translated so its head joint lies on the observed head position.
#include <ATen/ATen.h>

#include <string>

#include "geometry/skeleton.h"

namespace sage::eval {

enum class MotionFormat { Npy, Npz, Bvh };

// By extension (case-insensitive); fails naming the path for anything else.
MotionFormat motion_format_for(const std::string& path);

struct PlacedMotion {
  at::Tensor local_rotations;  // (T,22,3,3) float64
  at::Tensor trans;            // (T,3) SMPL root translation: root at trans + offsets[0]
  at::Tensor positions;        // (T,22,3) world joint positions
};

// Local rotations from the model's (T,132) 6D output, placed by the observed head positions
// (T,3) on `skeleton`.
PlacedMotion place_motion(const at::Tensor& rotation_6d, const at::Tensor& head_positions,
                          const geo::Skeleton& skeleton);

// The rotation taking AMASS's z-up world to BVH's y-up world: (x, y, z) -> (x, z, -y).
at::Tensor z_up_to_y_up();

// Writes `rotation_6d` (T,132) placed by head_positions (T,3) on `skeleton`, in the format of
// the extension. Atomic.
void write_motion(const std::string& path, const at::Tensor& rotation_6d,
                  const at::Tensor& head_positions, const geo::Skeleton& skeleton, double fps);

}  // namespace sage::eval
