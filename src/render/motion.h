#pragma once
// What the renderer and the viewer draw: joint positions of one body over time (z-up world,
// metres) with its kinematic tree, and the ways to get them: a prepared sequence (its ground
// truth), a prediction of 6D local rotations for a sequence (placed by the observed head, as
// evaluation places it), or a BVH file (y-up turned z-up, units scaled to metres).
#include <ATen/ATen.h>

#include <string>
#include <vector>

#include "data/sequence.h"
#include "io/bvh.h"

namespace sage::render {

struct Motion {
  std::string label;
  std::string source;        // the file it came from (named in errors), or empty
  at::Tensor joints;         // (T,J,3) float32 contiguous CPU, z-up world, metres
  std::vector<int> parents;  // J entries, -1 for the root(s)
  std::vector<int> sides;    // J entries: +1 left, -1 right, 0 centre; empty = unknown
  std::vector<int> tracked;  // joints observed by the headset/controllers (head, wrists)
  int head = -1;             // joint drawn with a head sphere above it, -1 = none
  double fps = 30;
  int num_frames() const { return joints.defined() ? int(joints.size(0)) : 0; }
  int num_joints() const { return joints.defined() ? int(joints.size(1)) : 0; }
  // The frame shown at `seconds` into the motion (held at the ends).
  int frame_at(double seconds) const;
  // Fails with `where` unless joints is (T,J,3), finite, and parents/sides/tracked fit J.
  void validate(const std::string& where) const;
};

// A path's extension in lower case (".png"), as the writers choose their format by it.
std::string extension_of(const std::string& path);

// The sequence's ground truth (joints_world).
Motion motion_from_sequence(const data::PreparedSequence& sequence,
                            const std::string& label = "ground truth");

// A prediction of local rotations for `sequence`: 6D (T,132) / (T,22,6) (columns 0 and 1 of
// each matrix) or axis-angle (T,66) / (T,22,3). Placed as evaluation places it: FK with the
// root at its rest position, then translated so that the head is at the sequence's
// head_transform translation. `where` names the prediction in errors.
Motion motion_from_prediction(const data::PreparedSequence& sequence, const at::Tensor& rotations,
                              const std::string& where, const std::string& label = "prediction");

// The joints of a BVH file, less a root that stays put while the body moves (a placeholder
// such as Bandai-Namco's joint_Root). y-up (BVH's convention; only a body clearly taller along
// z is taken as z-up) is turned z-up by +90 degrees about x; units become metres by the
// skeleton's height (data/bvh_retarget.h's detection for known namings, else a 1.7 m body).
Motion motion_from_bvh(const io::BvhMotion& bvh, const std::string& where, const std::string& label);

// A prediction file: .npy, or .npz with key "rotation_local", "prediction" or "poses" (or a
// single array). Shapes are checked by motion_from_prediction.
at::Tensor read_prediction(const std::string& path);

// Loads motions from files in order: a prepared sequence (.npz with joints_world) gives its
// ground truth and becomes the sequence for the predictions (.npy, or .npz without
// joints_world) that follow it; a .bvh / .bvh.gz gives its joints. `sequence_path`, if not
// empty, is loaded first. Fails for a prediction with no sequence before it.
std::vector<Motion> load_motions(const std::vector<std::string>& paths,
                                 const std::string& sequence_path = "");

// +1 / -1 / 0 from a joint name: "l_hip", "LeftArm", "Hand_L", "lowerback" -> 0.
int side_from_name(const std::string& name);

}  // namespace sage::render
