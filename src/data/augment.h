#pragma once
// Training-time posture augmentation (not in the released recipe). The training styles carry
// their heads over their chests, so a network trained on them alone meets a stooped user (the
// "elderly" style held out for validation: neck-to-head 24 degrees forward of vertical against
// 6 in "normal") with chest and shoulders placed as if upright, and its hands miss. A bend makes
// such postures from recorded motion: the three spine joints and the neck turn forward about
// the body's left-right axis, the head turns part of it back (a stooped person still looks
// ahead), and the arms follow the chest, so the sparse input (head and wrists) is recomputed.
// A crouch makes bent knees the same way: the body sinks and the legs fold to keep the feet.
#include "data/sequence.h"

namespace sage::data {

struct SpineBend {
  double spine_degrees = 0;  // forward bend shared equally by spine1-3; negative leans back
  double neck_degrees = 0;   // forward bend of the neck on top of it
  double head_share = 0;     // fraction of the whole bend the head turns back, in [0, 1]
};

// The sequence with its spine bent (SMPL 22-joint skeleton). The left-right axis is the
// horizontal direction from the right hip to the left hip, per frame; since every bend turns
// about that one world axis, each joint's bend is a rotation about it in its parent's frame.
// The pelvis, legs, root translation and every other local rotation (the arms' included) are
// unchanged. The result keeps the frame count; its first frame has no predecessor (identity
// rotation change, zero position change), as in build_sequence without dropping the first frame.
PreparedSequence bend_spine(const PreparedSequence& sequence, const SpineBend& bend);

// The sequence with the whole body `metres` lower and both feet where they were: per frame the
// root translation sinks by `metres` along z (up), then two-bone IK (engine::solve_two_bone)
// puts each ankle back on its recorded position with its recorded global rotation, the knee kept
// in its swivel plane (over the toes where the leg is straight), so the hips and knees flex. The feet below the ankles, the pelvis's
// rotation and the upper body are unchanged; the sparse input is recomputed. `metres` in
// [0, 0.5]; where a leg cannot fold that far the ankle stops short of its place.
PreparedSequence crouch(const PreparedSequence& sequence, double metres);

}  // namespace sage::data
