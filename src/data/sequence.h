#pragma once
// The canonical prepared sequence every SAGE stage reads: 22 SMPL joints in SMPL order, z-up,
// right-handed, metres, 60 fps, one self-contained .npz per sequence.
//
// npz keys (T frames, float32 unless noted):
//   rotation_local (T,132)  6D local rotations, joint-major (joint j at [6j, 6j+6))
//   sparse (T,54)           sparse input, data/features.h layout
//   joints_world (T,22,3)   FK positions
//   head_transform (T,4,4)  world transform of the head joint
//   root_orient (T,3), pose_body (T,63)  axis-angle (angle in [0, pi]) of joint 0 / joints 1-21
//   trans (T,3)             root translation: the root joint sits at trans + skeleton_offsets[0]
//   fps (float64 scalar), skeleton_parents (22, int64), skeleton_offsets (22,3)
//   source (string)         what the sequence was made from
//   prepare_options (string) the options that made it (re-runs compare them)
//   fk_error (float64 scalar) largest FK position error against the source, metres (0 if exact)
// FK(skeleton_offsets, rotation_local, trans) reproduces joints_world: the stored skeleton is the
// body model for the sequence everywhere downstream.
#include <ATen/ATen.h>

#include <string>

#include "geometry/skeleton.h"

namespace sage::data {

constexpr double kTargetFps = 60.0;

struct PreparedSequence {
  at::Tensor rotation_local, sparse, joints_world, head_transform, root_orient, pose_body, trans;
  double fps = kTargetFps;
  geo::Skeleton skeleton;
  std::string source;
  std::string prepare_options;
  double fk_error = 0;
  int64_t num_frames() const { return rotation_local.defined() ? rotation_local.size(0) : 0; }
};

// Builds every key from local rotations (T,22,3,3) and root translations (T,3) (SMPL convention:
// root joint at trans + offsets[0]) on a 22-joint SMPL-ordered skeleton. With drop_first_frame
// the first frame only serves as the predecessor of the second (its velocities), so the result
// has T-1 frames that all carry true rotation and position changes.
PreparedSequence build_sequence(const at::Tensor& local_rotations, const at::Tensor& trans,
                                const geo::Skeleton& skeleton, double fps, bool drop_first_frame);

// Root translations for a root that sits at world positions (T,3): trans = positions - offsets[0].
at::Tensor trans_from_root_positions(const at::Tensor& root_positions, const geo::Skeleton& skeleton);

// The first frame of `t` (frame-major) holding a non-finite value or one beyond `limit` in
// magnitude, or -1 when there is none.
int64_t first_bad_frame(const at::Tensor& t, double limit);

// Fails, naming `where`, the key and the first bad frame, unless every value is finite, every
// position (joints, translations, sparse positions) lies within 1e4 m and fps is in (0, 1000].
void require_usable_sequence(const PreparedSequence& sequence, const std::string& where);

// Writes a sequence that require_usable_sequence accepts (else fails naming `path`). Atomic.
void write_sequence(const std::string& path, const PreparedSequence& sequence);

// Reads a prepared sequence back, every key checked for presence and shape, and the values by
// require_usable_sequence.
PreparedSequence read_sequence(const std::string& path);

}  // namespace sage::data
