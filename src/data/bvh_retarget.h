#pragma once
// BVH motion capture onto the canonical 22-joint SMPL sequence (data/sequence.h).
//
// Each SMPL joint takes one source joint (a joint map). The mapped joint's global rotation is
// the source joint's global rotation, its local rotation parent_global^T * global, its offset
// the difference of the mapped rest positions. Source joints with no place (joint_Root,
// LHipJoint, Neck1, fingers, ...) are folded into their mapped neighbours' transforms; a missing
// joint (Bandai has two spine joints against SMPL's three) becomes a zero-length joint with the
// identity local rotation. Source units become metres, y-up becomes z-up (+90 degrees about x,
// applied to the world: global rotations are A * G, offsets stay in the source's rest frame, the
// way AMASS's root orientation carries SMPL's y-up body into its z-up world), and any frame rate
// becomes 60 fps. The root offset is zero, so `trans` is the pelvis world position.
#include <ATen/ATen.h>

#include <array>
#include <string>

#include "data/sequence.h"
#include "io/bvh.h"

namespace sage::data {

// source[j] = the source joint name for SMPL joint j, "" for a missing joint.
struct JointMap {
  std::string naming;  // "bandai-namco", "cmu", "cmu-motionbuilder", "smpl", "mixamo" or the map file
  std::array<std::string, geo::smpl::kNumJoints> source;
};

// Picks the first known naming whose joints all exist in the file (a "prefix:" namespace such
// as Mixamo's "mixamorig:" is ignored); fails naming the closest naming's missing joints.
JointMap detect_joint_map(const io::BvhMotion& motion, const std::string& where);

// A JSON object with every SMPL joint name as key (geometry/skeleton.h names) and a source joint
// name, or null / "" for a missing joint, as value.
JointMap load_joint_map(const std::string& path);

struct UnitChoice {
  double metres_per_unit = 1;
  std::string name;         // "centimetres", "CMU units", "--scale 0.01"
  std::string description;  // e.g. "centimetres (auto: skeleton height 134.1 units)"
};

// Units from the skeleton's height (bone lengths from left ankle to pelvis plus pelvis to head,
// pose independent): metres, CMU units (0.056444 m), centimetres or millimetres.
UnitChoice detect_units(const io::BvhMotion& motion, const JointMap& map, const std::string& where);

struct ResampledMotion {
  at::Tensor local_rotations;  // (T',J,3,3)
  at::Tensor trans;            // (T',3)
  std::string method;          // "as is", "every 2nd frame", "slerp from 30 fps"
};

// Frame rate conversion: frame times k / fps_out within the source's span; integer strides
// where fps_in is an exact multiple of fps_out, otherwise slerp of rotations and lerp of
// translations between the neighbouring source frames. Rates within 0.1% of an integer (BVH
// frame times such as 0.0333333) are taken as that integer.
ResampledMotion resample(const at::Tensor& local_rotations, const at::Tensor& trans, double fps_in,
                         double fps_out = kTargetFps);

struct BvhRetargetOptions {
  const JointMap* map = nullptr;  // null: detect_joint_map
  double scale = 0;               // metres per unit; 0: detect_units
};

struct BvhRetargetResult {
  PreparedSequence sequence;  // 60 fps, first frame dropped
  JointMap map;
  UnitChoice units;
  double source_fps = 0;
  int64_t source_frames = 0;
  std::string resampling;
  // Largest distance, over source frames and mapped joints, between the FK of the mapped
  // skeleton and the source BVH's own joint positions (metres, z-up): what folding loses.
  double fk_error = 0;
};

BvhRetargetResult retarget_bvh(const io::BvhMotion& motion, const std::string& where,
                               const BvhRetargetOptions& options = {});

}  // namespace sage::data
