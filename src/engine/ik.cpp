#include "engine/ik.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace sage::engine {

void translate(Posed& posed, const Vec3& shift) {
  for (auto& p : posed.position) p = add(p, shift);
}

namespace {

// A direction in the swivel plane, perpendicular to `u`: from `elbow_from_shoulder` when it is
// off the shoulder-target line, else the world's down (then backwards) axis.
Vec3 swivel_direction(const Vec3& elbow_from_shoulder, const Vec3& u) {
  Vec3 q = sub(elbow_from_shoulder, scale(u, dot(elbow_from_shoulder, u)));
  double n = norm(q);
  if (n > 1e-6 * std::max(norm(elbow_from_shoulder), 1e-3)) return scale(q, 1 / n);
  for (const Vec3& fallback : {Vec3{0, 0, -1}, Vec3{0, -1, 0}}) {
    q = sub(fallback, scale(u, dot(fallback, u)));
    n = norm(q);
    if (n > 1e-3) return scale(q, 1 / n);
  }
  return any_perpendicular(u);
}

}  // namespace

void turn_collar(const Body& body, const Limb& arm, const TrackedPoint& target, Mat3* local, Posed& posed,
                 const IkOptions& options) {
  const double reach = norm(body.offsets[arm.elbow]) + norm(body.offsets[arm.wrist]);
  const double collar_length = norm(body.offsets[arm.shoulder]);
  if (reach < kTiny) return;
  const double soft_start = reach - std::max(0.0, options.reach_softness) * reach;
  const int collar_parent = body.parents[arm.collar];

  // A bounded share of what the arm cannot reach.
  const double distance = norm(sub(target.position, posed.position[arm.shoulder]));
  const double excess = distance - soft_start;
  const double max_angle = options.collar_max_degrees * kPi / 180;
  if (excess > 0 && collar_length > kTiny && max_angle > 0 && options.collar_share > 0) {
    const Vec3 from = sub(posed.position[arm.shoulder], posed.position[arm.collar]);
    const Vec3 to = sub(target.position, posed.position[arm.collar]);
    const Vec3 axis = cross(from, to);
    const double s = norm(axis);
    if (s > kTiny) {
      const double full = std::atan2(s, dot(from, to));
      const double angle =
          std::min(full, max_angle * std::tanh(options.collar_share * excess / (collar_length * max_angle)));
      posed.global[arm.collar] = mul(axis_angle(scale(axis, 1 / s), angle), posed.global[arm.collar]);
      local[arm.collar] = transpose_mul(posed.global[collar_parent], posed.global[arm.collar]);
      // Re-pose the chain below the collar.
      for (int j : {arm.shoulder, arm.elbow, arm.wrist}) {
        const int p = body.parents[j];
        posed.global[j] = mul(posed.global[p], local[j]);
        posed.position[j] = add(posed.position[p], rotate(posed.global[p], body.offsets[j]));
      }
    }
  }
}

void solve_two_bone(const Body& body, const Limb& arm, const TrackedPoint& target, const Vec3& bend_direction,
                    Mat3* local, Posed& posed, const IkOptions& options) {
  const double upper = norm(body.offsets[arm.elbow]);
  const double lower = norm(body.offsets[arm.wrist]);
  const double reach = upper + lower;
  if (reach < kTiny) return;
  const double soft = std::max(0.0, options.reach_softness) * reach;
  const double soft_start = reach - soft;
  const Vec3 S = posed.position[arm.shoulder];
  const Vec3 E = posed.position[arm.elbow];
  const Vec3 W = posed.position[arm.wrist];
  Vec3 to_target = sub(target.position, S);
  double d = norm(to_target);
  Vec3 u;
  if (d > 1e-9) {
    u = scale(to_target, 1 / d);
  } else {  // target at the shoulder: keep the predicted arm's direction
    Vec3 fallback = norm(sub(W, S)) > 1e-9 ? sub(W, S) : sub(E, S);
    if (norm(fallback) < 1e-9) fallback = {0, 0, -1};
    u = scale(fallback, 1 / norm(fallback));
  }
  if (soft > 0 && d > soft_start) d = soft_start + soft * (1 - std::exp(-(d - soft_start) / soft));
  d = std::min(d, reach);
  d = std::max(d, std::fabs(upper - lower) + 1e-6 * reach);
  const Vec3 q = swivel_direction(bend_direction, u);
  double cos_a = (upper * upper + d * d - lower * lower) / (2 * std::max(upper, kTiny) * d);
  cos_a = std::clamp(cos_a, -1.0, 1.0);
  const double sin_a = std::sqrt(std::max(0.0, 1 - cos_a * cos_a));
  const Vec3 new_elbow = add(S, scale(add(scale(u, cos_a), scale(q, sin_a)), upper));
  const Vec3 new_wrist = add(S, scale(u, d));

  const Mat3 turn_upper = rotation_between(sub(E, S), sub(new_elbow, S));
  const Vec3 moved_forearm = rotate(turn_upper, sub(W, E));
  const Mat3 turn_lower = rotation_between(moved_forearm, sub(new_wrist, new_elbow));
  posed.global[arm.shoulder] = mul(turn_upper, posed.global[arm.shoulder]);
  posed.global[arm.elbow] = mul(turn_lower, mul(turn_upper, posed.global[arm.elbow]));
  // Forearm twist: the smallest rotations above leave the forearm's roll about its own axis as
  // it was, so the tracked wrist rotation would put the whole roll correction into the wrist
  // joint. The forearm takes it instead, so that the wrist keeps the twist the network gave it
  // (rolling the forearm about its axis moves no joint).
  const double forearm_length = norm(body.offsets[arm.wrist]);
  if (forearm_length > kTiny && options.forearm_roll_share != 0) {
    const Vec3 axis = scale(body.offsets[arm.wrist], 1 / forearm_length);  // elbow frame
    const double roll = twist_angle(transpose_mul(posed.global[arm.elbow], target.rotation), axis) -
                        twist_angle(local[arm.wrist], axis);
    posed.global[arm.elbow] =
        mul(posed.global[arm.elbow],
            axis_angle(axis, options.forearm_roll_share * std::remainder(roll, 2 * kPi)));
  }
  posed.global[arm.wrist] = target.rotation;
  posed.position[arm.elbow] = new_elbow;
  posed.position[arm.wrist] = new_wrist;
  local[arm.shoulder] = transpose_mul(posed.global[arm.collar], posed.global[arm.shoulder]);
  local[arm.elbow] = transpose_mul(posed.global[arm.shoulder], posed.global[arm.elbow]);
  local[arm.wrist] = transpose_mul(posed.global[arm.elbow], target.rotation);
}

void forward(const Body& body, const Mat3* local, Posed& posed, int from) {
  for (int j = from; j < 22; ++j) {
    const int p = body.parents[j];
    if (p < 0) {
      posed.global[j] = local[j];
      posed.position[j] = body.offsets[j];
    } else {
      posed.global[j] = mul(posed.global[p], local[j]);
      posed.position[j] = add(posed.position[p], rotate(posed.global[p], body.offsets[j]));
    }
  }
}

void place_by_head(const Body& body, const Mat3* local, const Vec3& head, Posed& posed) {
  forward(body, local, posed);
  translate(posed, sub(head, posed.position[smpl::kHead]));
}

bool all_finite(const Mat3* m, int count) {
  for (int i = 0; i < count; ++i)
    for (double v : m[i])
      if (!std::isfinite(v)) return false;
  return true;
}

TrackedFrame tracked_frame(const double* rotations, const double* positions) {
  TrackedFrame frame;
  TrackedPoint* points[3] = {&frame.head, &frame.left_wrist, &frame.right_wrist};
  for (int k = 0; k < 3; ++k) {
    std::copy_n(rotations + k * 9, 9, points[k]->rotation.begin());
    std::copy_n(positions + k * 3, 3, points[k]->position.begin());
  }
  return frame;
}

void lock_frame(const Body& body, const TrackedFrame& targets, Mat3* local, const IkOptions& options) {
  Posed posed;
  forward(body, local, posed);

  // Head: global rotation = tracked; the neck takes its share of the correction.
  const Mat3 correction = mul(targets.head.rotation, transpose(posed.global[smpl::kHead]));
  if (options.neck_share > 0) {
    const Mat3 neck_turn = partial_rotation(correction, std::min(options.neck_share, 1.0));
    const int neck_parent = body.parents[smpl::kNeck];
    local[smpl::kNeck] = transpose_mul(posed.global[neck_parent], mul(neck_turn, posed.global[smpl::kNeck]));
    forward(body, local, posed, smpl::kNeck);
  }
  local[smpl::kHead] = transpose_mul(posed.global[smpl::kNeck], targets.head.rotation);
  forward(body, local, posed, smpl::kHead);
  translate(posed, sub(targets.head.position, posed.position[smpl::kHead]));

  // Each arm: the collar's share, then two-bone IK in the swivel plane of the predicted elbow.
  for (const auto& [arm, target] : {std::pair{Limb{13, 16, 18, smpl::kLeftWrist}, targets.left_wrist},
                                    std::pair{Limb{14, 17, 19, smpl::kRightWrist}, targets.right_wrist}}) {
    turn_collar(body, arm, target, local, posed, options);
    const Vec3 elbow = sub(posed.position[arm.elbow], posed.position[arm.shoulder]);
    solve_two_bone(body, arm, target, elbow, local, posed, options);
  }
}

}  // namespace sage::engine
