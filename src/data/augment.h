#pragma once
// Training-time augmentation (not in the released recipe): new motion made from recorded motion.
//
// Posture. The training styles carry their heads over their chests, so a network trained on them
// alone meets a stooped user (the "elderly" style held out for validation: neck-to-head 24
// degrees forward of vertical against 6 in "normal") with chest and shoulders placed as if
// upright, and its hands miss. A bend makes such postures from recorded motion: the three spine
// joints and the neck turn forward about the body's left-right axis, the head turns part of it
// back (a stooped person still looks ahead), and the arms follow the chest, so the sparse input
// (head and wrists) is recomputed. A crouch makes bent knees the same way: the body sinks and the
// legs fold to keep the feet.
//
// Motion. A mirror image swaps left and right (a turn to the left becomes one to the right, a
// right-handed reach a left-handed one); time reversal plays locomotion backwards (a walk forward
// becomes one backward; only for motion whose reverse is still plausible, which the caller
// chooses); a speed change plays the motion faster or slower on the same 60 fps grid.
//
// Every function here takes and returns a sequence on the 22-joint SMPL skeleton (data/sequence.h)
// and recomputes every key from the new local rotations and root translations (build_sequence):
// the result's first frame has no predecessor (identity rotation change, zero position change in
// the sparse input), as in build_sequence without dropping the first frame. Source, prepare
// options and FK error are carried over.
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
// unchanged. The result keeps the frame count.
PreparedSequence bend_spine(const PreparedSequence& sequence, const SpineBend& bend);

// The sequence with the whole body `metres` lower and both feet where they were: per frame the
// root translation sinks by `metres` along z (up), then two-bone IK (engine::solve_two_bone)
// puts each ankle back on its recorded position with its recorded global rotation, the knee kept
// in its swivel plane (over the toes where the leg is straight), so the hips and knees flex. The
// feet below the ankles, the pelvis's rotation and the upper body are unchanged; the sparse input is recomputed. `metres` in
// [0, 0.5]; where a leg cannot fold that far the ankle stops short of its place.
PreparedSequence crouch(const PreparedSequence& sequence, double metres);

// The mirror image of the sequence through the world plane x = 0, W = diag(-1, 1, 1). Any
// vertical plane gives the same motion up to a turn about z (the up axis), so a fixed one serves
// whatever the body's heading. The reflection is made on the rotations relative to the body's
// T-pose (geometry/t_pose.h: every joint's frame x left, y up, z forward, S = diag(-1, 1, 1)),
// because the data's own rest frames need not be symmetric (Bandai-Namco's bones lie along their
// local x): joint j takes its mirror partner's (left <-> right; the pelvis, spine, neck and head
// their own) T-pose rotation as S L_partner S, the root W L_0 S, and the root's position is
// reflected. The skeleton stays the recorded one, so the local rotations stay in its rest frames,
// as every other sequence's: on a left-right symmetric body each world position is then W
// p_partner and the sparse input the reflection of the recorded one with the wrists swapped
// (rotations W R S', positions W p). Mirroring twice gives back the sequence (to float32
// rounding). Keeps the frame count.
PreparedSequence mirror(const PreparedSequence& sequence);

// The sequence played backwards: frame t takes the local rotations and root translation of frame
// T-1-t; the sparse input is recomputed, so for t >= 1 its rotation change is the transpose of the
// recorded one at frame T-t and its position change the negation of the recorded one at T-t.
// Reversing twice gives back every key on every frame (to float32 rounding) except the sparse
// velocity terms of frame 0, which are the identity and zero (the recorded ones where the
// recording had a predecessor, as prepared sequences do). Keeps the frame count.
PreparedSequence reverse_time(const PreparedSequence& sequence);

// The sequence played `factor` times faster, in [0.5, 2], on the same frame grid: frame k shows
// the motion at recorded frame k * factor, its root translation interpolated linearly and its
// local rotations by slerp (shortest path) between the neighbouring recorded frames
// (data::resample). floor((T-1)/factor)+1 frames, so the last one is at most the last recorded
// one. Factors within 0.1% of 1 or 2 are taken as exactly 1 or 2 (resample's tolerance for
// frame rates): a copy, or every second frame.
PreparedSequence change_speed(const PreparedSequence& sequence, double factor);

}  // namespace sage::data
