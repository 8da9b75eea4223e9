#include "data/augment.h"

#include <cmath>

#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::data {

namespace {

constexpr int kLeftHip = 1, kRightHip = 2, kNeck = 12, kHead = 15;
constexpr int kSpine[] = {3, 6, 9};

// Rotations (T,3,3) by `radians` about unit axes (T,3).
at::Tensor rotations_about(const at::Tensor& axes, double radians) {
  return geo::axis_angle_to_matrix(axes * radians);
}

}  // namespace

PreparedSequence bend_spine(const PreparedSequence& sequence, const SpineBend& bend) {
  const std::string where = "bend_spine";
  for (double degrees : {bend.spine_degrees, bend.neck_degrees})
    if (!std::isfinite(degrees) || std::abs(degrees) > 90)
      fail(where, "expected bends of at most 90 degrees, got " + std::to_string(degrees));
  if (!(bend.head_share >= 0 && bend.head_share <= 1))
    fail(where, "expected a head share in [0, 1], got " + std::to_string(bend.head_share));
  const int64_t T = sequence.num_frames();
  auto local = geo::sixd_to_matrix(sequence.rotation_local.to(at::kDouble).reshape({T, -1, 6}));
  if (local.size(1) != 22) fail(where, "expected the 22-joint SMPL skeleton");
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

  PreparedSequence out = build_sequence(bent, sequence.trans, sequence.skeleton, sequence.fps,
                                        /*drop_first_frame=*/false);
  out.source = sequence.source;
  out.prepare_options = sequence.prepare_options;
  out.fk_error = sequence.fk_error;
  return out;
}

}  // namespace sage::data
