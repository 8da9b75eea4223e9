#pragma once
// The T-pose every skeleton the project writes is given (BVH, npz, glTF, the tracker's
// skeleton): standing upright, arms horizontal, facing forward, in SMPL's body axes (x left,
// y up, z forward), with the body's own bone lengths and joint rotations relative to that rest.
//
// The networks speak the rest frames of the data they were trained on (for Bandai-Namco motion:
// every bone along its joint's local x, the body lying flat). Re-expressing a motion in the
// T-pose changes nothing in the world: with C_j the global rotation of joint j when the body's
// own skeleton is posed in the T-pose,
//   offsets   o'_j = C_parent o_j        (the root's rest position stays)
//   rotations L'_j = C_parent L_j C_j^T  (the root: L'_0 = L_0 C_0^T)
// so global rotations become G_j C_j^T and every joint's world position is the same.
//
// C_j: pelvis and spine3 (the joints with several children) are turned so that the spine
// points up and the hips / collars lie level left to right; every other joint with a child
// takes the smallest turn from its parent's that points its bone along the T-pose direction
// (spine and head up, legs down, feet forward, arms out to the side); joints without a child
// (head, feet, wrists) and zero-length bones keep their parent's. A body already in SMPL's
// T-pose keeps (nearly) the identity.
//
// A zero-length bone inside a chain (Bandai-Namco's spine2 on spine1: its data has two spine
// joints against SMPL's three) is folded, so that no bone of the T-pose has zero length: with p
// the joint's parent and c its only child, L'_p = C_pp L_p L_j C_j^T (the two rotations in one),
// L'_j = I, and the joint moves to the middle of its child's bone (o'_j = o'_c = C_j o_c / 2).
// Every other joint stays where it was (to within twice the folded bone's length); the folded
// one lies midway between its parent and its child.
#include <array>

#include "engine/ik.h"

namespace sage::engine {

struct TPose {
  std::array<Mat3, 22> frames;    // C_j
  Body body;                      // the same body with T-pose offsets C_parent o_j
  std::array<bool, 22> folded{};  // joints whose zero-length bone is folded into their parent
};

// A bone shorter than this (metres) is a zero-length one.
constexpr double kFoldLength = 1e-4;

TPose t_pose(const Body& body);

// Local rotations (22, SMPL order) relative to the body's own rest, re-expressed relative to
// the T-pose, and back. `in` and `out` may be the same buffer.
void to_t_pose(const TPose& pose, const Mat3* in, Mat3* out);
void from_t_pose(const TPose& pose, const Mat3* in, Mat3* out);

// World positions of the model's body (22, any frame of reference) made those of the T-pose
// skeleton: each folded joint moved to the middle of its parent and child.
void place_folded_joints(const TPose& pose, Vec3* positions);

// A motion file the project writes (the .npz of `sage infer`) keeps the T-pose offsets as
// skeleton_offsets, the frames C_j (22,3,3) and the folded joints (their indices, when there are
// any) under these keys, so that the model's own body can be had back from it
// (o_j = C_parent^T o'_j; a folded joint's offset 0, its child's C_j^T (o'_j + o'_c)): readers
// of skeletons do that.
constexpr const char* kModelFramesKey = "skeleton_model_frames";
constexpr const char* kFoldedJointsKey = "skeleton_folded_joints";
// And the folded joints' own local rotations (T, n*3) axis-angle, in the model's rest, which
// the T-pose rotations hold only as a product with their parents': readers of the motion
// split that product back with them, so that the model's rotations return exactly.
constexpr const char* kFoldedPosesKey = "folded_joint_poses";
// The model's body from `pose.frames`, `pose.folded` and the T-pose `pose.body`.
Body body_from_t_pose(const TPose& pose);

// The offset of a joint without a child to the End Site a BVH or a mesh ends it with: along
// the joint's own bone (`offset`, from its parent, in the T-pose), half its length and at
// least 5 cm; zero for a zero-length bone.
Vec3 end_site_offset(const Vec3& offset);

}  // namespace sage::engine
