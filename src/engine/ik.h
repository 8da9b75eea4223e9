#pragma once
// Tracked-point lock: a closed-form correction of a predicted SMPL body so that it reaches the
// three points a VR user is tracked by. The head and both wrists are observed; the network's
// body gets near them, this puts them there.
//
// Per frame, in this order:
//   1. Place the body by the head (FK with the root at its rest position, then translated so
//      the head joint lies on the tracked head), as the evaluation protocol does.
//   2. Head: its global rotation becomes the tracked one; the neck takes `neck_share` of the
//      correction so a large one does not bend the skull alone. The body is placed again.
//   3. Each arm: where the tracked wrist lies beyond the soft reach, the collar turns towards it
//      by a bounded angle; then two-bone IK (shoulder-elbow-wrist) puts the wrist on the target
//      with the elbow kept in the network's swivel plane (the plane of shoulder, target and
//      predicted elbow), and the wrist's global rotation becomes the tracked one.
// Targets closer than the soft reach are met exactly; beyond it the arm extends smoothly
// towards full extension (no snap, no NaN), pointing at the target.
//
// Frames: everything in the body's world frame (AMASS: z-up, metres). No allocation: it runs on
// the caller's buffers. geometry/ik.h applies it to tensors.
#include <array>

#include "engine/geometry.h"
#include "engine/body.h"

namespace sage::engine {

struct IkOptions {
  // The last share of the arm's reach (shoulder to wrist, fully extended) over which the wrist
  // approaches its target asymptotically instead of snapping the arm straight.
  double reach_softness = 0.02;
  // Beyond the soft reach the collar rotates towards the target by up to this many degrees,
  // taking `collar_share` of the missing distance at first.
  double collar_max_degrees = 15.0;
  double collar_share = 0.5;
  // Share of the head's rotation correction the neck takes (0: the head joint alone).
  double neck_share = 0.5;
  // Share of the wrist's roll correction (about the forearm) the elbow takes; the wrist keeps
  // the rest (0: the tracked rotation's whole roll change lands in the wrist joint).
  double forearm_roll_share = 1.0;
};

struct TrackedPoint {
  Mat3 rotation;  // global
  Vec3 position;  // world
};

// The observed joints of one frame, in the order of the sparse input.
struct TrackedFrame {
  TrackedPoint head, left_wrist, right_wrist;
};

// The targets of one frame from contiguous float64 rows: rotations 3 x (3x3 row-major) and
// positions 3 x 3, in the order head, left wrist, right wrist.
TrackedFrame tracked_frame(const double* rotations, const double* positions);

// Global rotations and world positions of every joint.
struct Posed {
  std::array<Mat3, 22> global;
  std::array<Vec3, 22> position;
};
// FK of local rotations (22, SMPL order) with the root at its rest position, for joints from
// `from` on (those before it already posed).
void forward(const Body& body, const Mat3* local, Posed& posed, int from = 0);
// Every joint of `posed` moved by `shift` (world).
void translate(Posed& posed, const Vec3& shift);
// FK, then the body translated so that its head joint lies on `head` (the evaluation's
// placement, SAGE.md section 7).
void place_by_head(const Body& body, const Mat3* local, const Vec3& head, Posed& posed);

// A chain of two bones below a base joint: collar, shoulder, elbow, wrist for an arm; pelvis, hip,
// knee, ankle for a leg.
struct Limb {
  int collar, shoulder, elbow, wrist;
};
// Step 3 above for one limb of a body posed in `posed` (world positions), in two parts. Each
// updates `local` and the limb's joints in `posed` (not the joints below the wrist).
// The collar's bounded turn towards a target beyond the soft reach (none with
// options.collar_max_degrees 0).
void turn_collar(const Body& body, const Limb& limb, const TrackedPoint& target, Mat3* local, Posed& posed,
                 const IkOptions& options);
// Two-bone IK: the wrist on the target, with the target's global rotation, and the elbow in the
// plane of the shoulder, the target and `bend_direction` (world; its part across the
// shoulder-target line is the way the elbow bends out).
void solve_two_bone(const Body& body, const Limb& limb, const TrackedPoint& target,
                    const Vec3& bend_direction, Mat3* local, Posed& posed, const IkOptions& options);
// One frame: local rotations (22, SMPL order) corrected in place.
void lock_frame(const Body& body, const TrackedFrame& targets, Mat3* local_rotations,
                const IkOptions& options = {});
bool all_finite(const Mat3* m, int count);

}  // namespace sage::engine
