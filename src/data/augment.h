#pragma once
// Training-time posture augmentation (not in the released recipe). The training styles carry
// their heads over their chests, so a network trained on them alone meets a stooped user (the
// "elderly" style held out for validation: neck-to-head 24 degrees forward of vertical against
// 6 in "normal") with chest and shoulders placed as if upright, and its hands miss. A bend makes
// such postures from recorded motion: the three spine joints and the neck turn forward about
// the body's left-right axis, the head turns part of it back (a stooped person still looks
// ahead), and the arms follow the chest, so the sparse input (head and wrists) is recomputed.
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

}  // namespace sage::data
