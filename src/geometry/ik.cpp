#include "geometry/ik.h"

#include <algorithm>
#include <cmath>

#include "sage/error.h"

namespace sage::geo {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kTiny = 1e-12;

Vec3 add(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
Vec3 scale(const Vec3& a, double s) { return {a[0] * s, a[1] * s, a[2] * s}; }
double dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
double norm(const Vec3& a) { return std::sqrt(dot(a, a)); }
Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}

Mat3 mul(const Mat3& a, const Mat3& b) {
  Mat3 c{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      c[i * 3 + j] = a[i * 3] * b[j] + a[i * 3 + 1] * b[3 + j] + a[i * 3 + 2] * b[6 + j];
  return c;
}
Mat3 transpose_mul(const Mat3& a, const Mat3& b) {  // a^T b
  Mat3 c{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      c[i * 3 + j] = a[i] * b[j] + a[3 + i] * b[3 + j] + a[6 + i] * b[6 + j];
  return c;
}
Mat3 transpose(const Mat3& m) {
  return {m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]};
}
Vec3 rotate(const Mat3& m, const Vec3& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}

// Rodrigues: rotation by `angle` about the unit `axis`.
Mat3 axis_angle(const Vec3& axis, double angle) {
  const double c = std::cos(angle), s = std::sin(angle), t = 1 - c;
  const double x = axis[0], y = axis[1], z = axis[2];
  return {t * x * x + c,     t * x * y - s * z, t * x * z + s * y,
          t * x * y + s * z, t * y * y + c,     t * y * z - s * x,
          t * x * z - s * y, t * y * z + s * x, t * z * z + c};
}

// A unit vector perpendicular to unit `u`.
Vec3 any_perpendicular(const Vec3& u) {
  const Vec3 helper = std::fabs(u[0]) < 0.9 ? Vec3{1, 0, 0} : Vec3{0, 1, 0};
  Vec3 p = cross(u, helper);
  return scale(p, 1 / norm(p));
}

// The smallest rotation taking the direction of `from` to that of `to` (identity when either
// is zero).
Mat3 rotation_between(const Vec3& from, const Vec3& to) {
  const double nf = norm(from), nt = norm(to);
  if (nf < kTiny || nt < kTiny) return {1, 0, 0, 0, 1, 0, 0, 0, 1};
  const Vec3 a = scale(from, 1 / nf), b = scale(to, 1 / nt);
  const Vec3 axis = cross(a, b);
  const double s = norm(axis), c = std::clamp(dot(a, b), -1.0, 1.0);
  if (s < 1e-12) {
    if (c > 0) return {1, 0, 0, 0, 1, 0, 0, 0, 1};
    return axis_angle(any_perpendicular(a), kPi);
  }
  return axis_angle(scale(axis, 1 / s), std::atan2(s, c));
}

// The rotation R scaled to `share` of its angle (about the same axis).
Mat3 partial_rotation(const Mat3& R, double share) {
  const double trace = R[0] + R[4] + R[8];
  const double c = std::clamp((trace - 1) / 2, -1.0, 1.0);
  const double angle = std::acos(c);
  if (angle < 1e-9) return {1, 0, 0, 0, 1, 0, 0, 0, 1};
  Vec3 axis{R[7] - R[5], R[2] - R[6], R[3] - R[1]};
  double n = norm(axis);
  if (n < 1e-9) {  // angle near pi: the axis from the symmetric part
    const int k = (R[0] >= R[4] && R[0] >= R[8]) ? 0 : (R[4] >= R[8] ? 1 : 2);
    axis = {R[k] + (k == 0 ? 1 : 0), R[3 + k] + (k == 1 ? 1 : 0), R[6 + k] + (k == 2 ? 1 : 0)};
    n = norm(axis);
    if (n < kTiny) return {1, 0, 0, 0, 1, 0, 0, 0, 1};
  }
  return axis_angle(scale(axis, 1 / n), angle * share);
}

// The angle of the twist part of R about the unit `axis` (R = twist * swing, the swing about an
// axis perpendicular to `axis`), in (-pi, pi].
double twist_angle(const Mat3& R, const Vec3& axis) {
  // Quaternion of R (Shepperd's method, w >= 0 branch chosen by the largest diagonal term).
  const double trace = R[0] + R[4] + R[8];
  double w, x, y, z;
  if (trace > 0) {
    const double s = 2 * std::sqrt(1 + trace);
    w = s / 4, x = (R[7] - R[5]) / s, y = (R[2] - R[6]) / s, z = (R[3] - R[1]) / s;
  } else if (R[0] >= R[4] && R[0] >= R[8]) {
    const double s = 2 * std::sqrt(std::max(kTiny, 1 + R[0] - R[4] - R[8]));
    w = (R[7] - R[5]) / s, x = s / 4, y = (R[1] + R[3]) / s, z = (R[2] + R[6]) / s;
  } else if (R[4] >= R[8]) {
    const double s = 2 * std::sqrt(std::max(kTiny, 1 + R[4] - R[0] - R[8]));
    w = (R[2] - R[6]) / s, x = (R[1] + R[3]) / s, y = s / 4, z = (R[5] + R[7]) / s;
  } else {
    const double s = 2 * std::sqrt(std::max(kTiny, 1 + R[8] - R[0] - R[4]));
    w = (R[3] - R[1]) / s, x = (R[2] + R[6]) / s, y = (R[5] + R[7]) / s, z = s / 4;
  }
  const double along = x * axis[0] + y * axis[1] + z * axis[2];
  if (std::fabs(along) < kTiny && std::fabs(w) < kTiny) return 0;  // pure half-turn swing
  return 2 * std::atan2(along, w);
}

// Global rotations and positions of every joint (root at its rest position).
struct Posed {
  std::array<Mat3, 22> global;
  std::array<Vec3, 22> position;
};

void forward(const IkBody& body, const Mat3* local, Posed& posed, int from = 0) {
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

void translate(Posed& posed, const Vec3& shift) {
  for (auto& p : posed.position) p = add(p, shift);
}

struct Arm {
  int collar, shoulder, elbow, wrist;
};

// A direction in the swivel plane, perpendicular to `u`: from the predicted elbow when it is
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

void lock_arm(const IkBody& body, const Arm& arm, const TrackedPoint& target, Mat3* local,
              Posed& posed, const IkOptions& options) {
  const double upper = norm(body.offsets[arm.elbow]);
  const double lower = norm(body.offsets[arm.wrist]);
  const double collar_length = norm(body.offsets[arm.shoulder]);
  const double reach = upper + lower;
  if (reach < kTiny) return;
  const double soft = std::max(0.0, options.reach_softness) * reach;
  const double soft_start = reach - soft;
  const int collar_parent = body.parents[arm.collar];

  // Collar: a bounded share of what the arm cannot reach.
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
      const double angle = std::min(
          full, max_angle * std::tanh(options.collar_share * excess / (collar_length * max_angle)));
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

  // Two-bone IK in the swivel plane of the predicted elbow.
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
  if (soft > 0 && d > soft_start)
    d = soft_start + soft * (1 - std::exp(-(d - soft_start) / soft));
  d = std::min(d, reach);
  d = std::max(d, std::fabs(upper - lower) + 1e-6 * reach);
  const Vec3 q = swivel_direction(sub(E, S), u);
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
    posed.global[arm.elbow] = mul(posed.global[arm.elbow],
                                  axis_angle(axis, options.forearm_roll_share * std::remainder(roll, 2 * kPi)));
  }
  posed.global[arm.wrist] = target.rotation;
  posed.position[arm.elbow] = new_elbow;
  posed.position[arm.wrist] = new_wrist;
  local[arm.shoulder] = transpose_mul(posed.global[arm.collar], posed.global[arm.shoulder]);
  local[arm.elbow] = transpose_mul(posed.global[arm.shoulder], posed.global[arm.elbow]);
  local[arm.wrist] = transpose_mul(posed.global[arm.elbow], target.rotation);
}

bool all_finite(const Mat3* m, int count) {
  for (int i = 0; i < count; ++i)
    for (double v : m[i])
      if (!std::isfinite(v)) return false;
  return true;
}

}  // namespace

TrackedFrame tracked_frame(const double* rotations, const double* positions) {
  TrackedFrame frame;
  TrackedPoint* points[3] = {&frame.head, &frame.left_wrist, &frame.right_wrist};
  for (int k = 0; k < 3; ++k) {
    std::copy_n(rotations + k * 9, 9, points[k]->rotation.begin());
    std::copy_n(positions + k * 3, 3, points[k]->position.begin());
  }
  return frame;
}

IkBody ik_body(const Skeleton& skeleton, const char* where) {
  skeleton.validate(where);
  if (skeleton.num_joints() != smpl::kNumJoints)
    fail(where, "the tracked-point lock needs the 22-joint SMPL body, got " +
                    std::to_string(skeleton.num_joints()) + " joints");
  IkBody body;
  auto offsets = skeleton.offsets.to(at::kCPU, at::kDouble).contiguous();
  const double* o = offsets.data_ptr<double>();
  for (int j = 0; j < smpl::kNumJoints; ++j) {
    if (skeleton.parents[j] != smpl::kParents[j])
      fail(where, "joint " + std::to_string(j) + " has parent " +
                      std::to_string(skeleton.parents[j]) + ", expected SMPL's " +
                      std::to_string(smpl::kParents[j]));
    body.parents[j] = skeleton.parents[j];
    body.offsets[j] = {o[j * 3], o[j * 3 + 1], o[j * 3 + 2]};
  }
  return body;
}

void lock_frame(const IkBody& body, const TrackedFrame& targets, Mat3* local,
                const IkOptions& options) {
  constexpr int kNeck = 12;
  Posed posed;
  forward(body, local, posed);

  // Head: global rotation = tracked; the neck takes its share of the correction.
  const Mat3 correction = mul(targets.head.rotation, transpose(posed.global[smpl::kHead]));
  if (options.neck_share > 0) {
    const Mat3 neck_turn = partial_rotation(correction, std::min(options.neck_share, 1.0));
    const int neck_parent = body.parents[kNeck];
    local[kNeck] = transpose_mul(posed.global[neck_parent], mul(neck_turn, posed.global[kNeck]));
    forward(body, local, posed, kNeck);
  }
  local[smpl::kHead] = transpose_mul(posed.global[kNeck], targets.head.rotation);
  forward(body, local, posed, smpl::kHead);
  translate(posed, sub(targets.head.position, posed.position[smpl::kHead]));

  lock_arm(body, {13, 16, 18, smpl::kLeftWrist}, targets.left_wrist, local, posed, options);
  lock_arm(body, {14, 17, 19, smpl::kRightWrist}, targets.right_wrist, local, posed, options);
}

at::Tensor lock_to_tracked_points(const Skeleton& skeleton, const at::Tensor& local_rotations,
                                  const at::Tensor& tracked_rotations,
                                  const at::Tensor& tracked_positions, const IkOptions& options) {
  const IkBody body = ik_body(skeleton, "tracked-point lock");
  auto shape = [](const at::Tensor& t) {
    return t.defined() ? c10::str(t.sizes()) : std::string("none");
  };
  if (!local_rotations.defined() || local_rotations.dim() != 4 ||
      local_rotations.size(1) != smpl::kNumJoints || local_rotations.size(2) != 3 ||
      local_rotations.size(3) != 3)
    fail("tracked-point lock", "expected local rotations (T,22,3,3), got " + shape(local_rotations));
  const int64_t T = local_rotations.size(0);
  if (!tracked_rotations.defined() ||
      tracked_rotations.sizes() != at::IntArrayRef({T, 3, 3, 3}))
    fail("tracked-point lock", "expected tracked rotations (" + std::to_string(T) +
                                   ",3,3,3), got " + shape(tracked_rotations));
  if (!tracked_positions.defined() || tracked_positions.sizes() != at::IntArrayRef({T, 3, 3}))
    fail("tracked-point lock", "expected tracked positions (" + std::to_string(T) +
                                   ",3,3), got " + shape(tracked_positions));
  at::Tensor out = local_rotations.to(at::kCPU, at::kDouble).contiguous().clone();
  auto rotations = tracked_rotations.to(at::kCPU, at::kDouble).contiguous();
  auto positions = tracked_positions.to(at::kCPU, at::kDouble).contiguous();
  Mat3* local = reinterpret_cast<Mat3*>(out.data_ptr<double>());
  const double* R = rotations.data_ptr<double>();
  const double* P = positions.data_ptr<double>();
  for (int64_t t = 0; t < T; ++t) {
    const TrackedFrame frame = tracked_frame(R + t * 27, P + t * 9);
    Mat3* frame_local = local + t * smpl::kNumJoints;
    std::array<Mat3, 22> before;
    std::copy(frame_local, frame_local + 22, before.begin());
    lock_frame(body, frame, frame_local, options);
    // Non-finite targets (or a body) leave the frame as the network made it.
    if (!all_finite(frame_local, 22)) std::copy(before.begin(), before.end(), frame_local);
  }
  return out;
}

}  // namespace sage::geo
