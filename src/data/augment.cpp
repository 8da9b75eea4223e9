#include "data/augment.h"

#include <cmath>

#include "data/bvh_retarget.h"
#include "engine/foot_lock.h"
#include "engine/ik.h"
#include "geometry/fk.h"
#include "geometry/ik.h"
#include "geometry/rotation.h"
#include "geometry/t_pose.h"
#include "sage/error.h"

namespace sage::data {

namespace {

using geo::smpl::kHead;
using geo::smpl::kLeftHip;
using geo::smpl::kNeck;
using geo::smpl::kRightHip;
constexpr int kSpine[] = {3, 6, 9};
// Each SMPL joint's mirror partner: left and right swap, the pelvis, spine, neck and head stay.
constexpr int64_t kMirrorPartner[22] = {0,  2,  1,  3,  5,  4,  6,  8,  7,  9,  11,
                                        10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20};

// Rotations (T,3,3) by `radians` about unit axes (T,3).
at::Tensor rotations_about(const at::Tensor& axes, double radians) {
  return geo::axis_angle_to_matrix(axes * radians);
}

// The sequence's local rotations as matrices, (T,22,3,3) float64; fails naming `where` unless
// the skeleton has SMPL's 22 joints.
at::Tensor local_rotations(const PreparedSequence& sequence, const std::string& where) {
  const int64_t T = sequence.num_frames();
  auto local = geo::sixd_to_matrix(sequence.rotation_local.to(at::kDouble).reshape({T, -1, 6}));
  if (local.size(1) != 22) fail(where, "expected the 22-joint SMPL skeleton");
  return local;
}

// `sequence` posed anew (local rotations (T,22,3,3), translations (T,3), on `skeleton`), keeping
// its provenance. Every frame is kept: the first has no predecessor (identity rotation change,
// zero position change), as in build_sequence without dropping the first frame.
PreparedSequence rebuilt(const PreparedSequence& sequence, const at::Tensor& local, const at::Tensor& trans,
                         const geo::Skeleton& skeleton) {
  PreparedSequence out = build_sequence(local, trans, skeleton, sequence.fps, /*drop_first_frame=*/false);
  out.source = sequence.source;
  out.prepare_options = sequence.prepare_options;
  out.fk_error = sequence.fk_error;
  return out;
}

}  // namespace

PreparedSequence bend_spine(const PreparedSequence& sequence, const SpineBend& bend) {
  const std::string where = "bend_spine";
  for (double degrees : {bend.spine_degrees, bend.neck_degrees})
    if (!std::isfinite(degrees) || std::abs(degrees) > 90)
      fail(where, "expected bends of at most 90 degrees, got " + std::to_string(degrees));
  if (!(bend.head_share >= 0 && bend.head_share <= 1))
    fail(where, "expected a head share in [0, 1], got " + std::to_string(bend.head_share));
  auto local = local_rotations(sequence, where);
  auto fk = geo::forward_kinematics(sequence.skeleton, local, sequence.trans.to(at::kDouble));

  // Left-right axis in the world: right hip -> left hip, made horizontal (z is up).
  auto across = fk.positions.select(1, kLeftHip) - fk.positions.select(1, kRightHip);
  across.select(1, 2).zero_();
  across = geo::normalize(across);

  // A bend about the world axis `across` applied at joint j is, in j's local frame, a
  // pre-rotation about that axis seen from j's parent: G_p^T across. Bends about one axis
  // commute with it, so the original parents' rotations give the same axis as the bent ones.
  auto bent = local.clone();
  auto turn = [&](int joint, double radians) {
    const int parent = sequence.skeleton.parents[size_t(joint)];
    auto parent_axes =
        at::matmul(fk.global_rotations.select(1, parent).transpose(1, 2), across.unsqueeze(-1)).squeeze(-1);
    bent.select(1, joint).copy_(at::matmul(rotations_about(parent_axes, radians), local.select(1, joint)));
  };
  const double spine = bend.spine_degrees * M_PI / 180.0, neck = bend.neck_degrees * M_PI / 180.0;
  for (int joint : kSpine) turn(joint, spine / 3.0);
  turn(kNeck, neck);
  turn(kHead, -(spine + neck) * bend.head_share);

  return rebuilt(sequence, bent, sequence.trans, sequence.skeleton);
}

PreparedSequence crouch(const PreparedSequence& sequence, double metres) {
  const std::string where = "crouch";
  if (!(metres >= 0 && metres <= 0.5))
    fail(where, "expected a crouch of 0 to 0.5 m, got " + std::to_string(metres));
  const int64_t T = sequence.num_frames();
  auto local = local_rotations(sequence, where).contiguous();
  const engine::Body body = geo::body_of(sequence.skeleton, "crouch");
  auto trans = sequence.trans.to(at::kDouble).contiguous().clone();
  // The legs' IK options: no forearm roll, a hard reach.
  engine::IkOptions legs;
  legs.forearm_roll_share = 0;
  legs.reach_softness = 0;
  auto* rotations = reinterpret_cast<engine::Mat3*>(local.data_ptr<double>());
  double* t = trans.data_ptr<double>();
  for (int64_t f = 0; f < T; ++f) {
    engine::Mat3* frame = rotations + f * 22;
    engine::Posed posed;
    engine::forward(body, frame, posed);
    engine::translate(posed, {t[3 * f], t[3 * f + 1], t[3 * f + 2]});
    engine::TrackedPoint feet[2];
    for (int k = 0; k < 2; ++k)
      feet[k] = {posed.global[engine::kLegs[k].wrist], posed.position[engine::kLegs[k].wrist]};
    engine::translate(posed, {0, 0, -metres});
    t[3 * f + 2] -= metres;
    // The knee folds in its recorded plane; a straight (or overstretched) knee folds over the
    // toes, where a knee bends.
    for (int k = 0; k < 2; ++k)
      engine::solve_two_bone(body, engine::kLegs[k], feet[k], engine::knee_bend_direction(posed, k), frame,
                             posed, legs);
  }
  return rebuilt(sequence, local, trans, sequence.skeleton);
}

PreparedSequence mirror(const PreparedSequence& sequence) {
  auto local = local_rotations(sequence, "mirror");
  const auto partners = at::tensor(at::ArrayRef<int64_t>(kMirrorPartner, 22), at::kLong);
  // A body's own rest frames are its data's (Bandai-Namco's bones lie along their local x), so
  // the reflection is made where every joint's frame is the same: relative to the T-pose
  // (x left, y up, z forward), where the sagittal reflection is x -> -x for every joint. Global
  // rotations reflect as W G S (W the world's reflection, S the T-pose's); SMPL's tree is
  // symmetric (a partner's parent is the parent's partner), so a joint's local rotation is its
  // partner's as S L S, and the root's W L S. The body stays the recorded one: a symmetric
  // skeleton's mirror image is itself.
  const geo::TPoseMotion t = geo::to_t_pose(sequence.skeleton, local, "mirror");
  const auto S = at::diag(at::tensor({-1.0, 1.0, 1.0}, at::kDouble));
  const auto W = S;  // the world's x = 0 plane: vertical, since z is up
  auto mirrored = at::matmul(at::matmul(S, t.local_rotations.index_select(1, partners)), S);
  mirrored.select(1, 0).copy_(at::matmul(at::matmul(W, t.local_rotations.select(1, 0)), S));
  const auto offsets = sequence.skeleton.offsets.to(at::kDouble);
  auto root = sequence.trans.to(at::kDouble) + offsets[0];
  return rebuilt(sequence, geo::from_t_pose(t.pose, mirrored),
                 trans_from_root_positions(at::matmul(root, W), sequence.skeleton), sequence.skeleton);
}

PreparedSequence reverse_time(const PreparedSequence& sequence) {
  auto local = local_rotations(sequence, "reverse_time");
  return rebuilt(sequence, local.flip({0}), sequence.trans.to(at::kDouble).flip({0}), sequence.skeleton);
}

PreparedSequence change_speed(const PreparedSequence& sequence, double factor) {
  const std::string where = "change_speed";
  if (!(factor >= 0.5 && factor <= 2))
    fail(where, "expected a speed factor in [0.5, 2], got " + std::to_string(factor));
  auto local = local_rotations(sequence, where);
  // resample puts output frame k at source frame k * fps_in / fps_out: here k * factor.
  const ResampledMotion faster = resample(local, sequence.trans.to(at::kDouble), factor, 1.0);
  return rebuilt(sequence, faster.local_rotations, faster.trans, sequence.skeleton);
}

}  // namespace sage::data
