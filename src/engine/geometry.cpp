#include "engine/geometry.h"

#include <algorithm>
#include <cmath>

namespace sage::engine {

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
    for (int j = 0; j < 3; ++j) c[i * 3 + j] = a[i] * b[j] + a[3 + i] * b[3 + j] + a[6 + i] * b[6 + j];
  return c;
}
Mat3 transpose(const Mat3& m) { return {m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]}; }
Vec3 rotate(const Mat3& m, const Vec3& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}

// Rodrigues: rotation by `angle` about the unit `axis`.
Mat3 axis_angle(const Vec3& axis, double angle) {
  const double c = std::cos(angle), s = std::sin(angle), t = 1 - c;
  const double x = axis[0], y = axis[1], z = axis[2];
  return {t * x * x + c,     t * x * y - s * z, t * x * z + s * y, t * x * y + s * z, t * y * y + c,
          t * y * z - s * x, t * x * z - s * y, t * y * z + s * x, t * z * z + c};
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
  const Quat q = matrix_to_quaternion(R);
  const double along = q[1] * axis[0] + q[2] * axis[1] + q[3] * axis[2];
  if (std::fabs(along) < kTiny && std::fabs(q[0]) < kTiny) return 0;  // pure half-turn swing
  return 2 * std::atan2(along, q[0]);
}

Mat3 quaternion_to_matrix(const Quat& q_in) {
  const double n = std::sqrt(q_in[0] * q_in[0] + q_in[1] * q_in[1] + q_in[2] * q_in[2] + q_in[3] * q_in[3]);
  const double w = q_in[0] / n, x = q_in[1] / n, y = q_in[2] / n, z = q_in[3] / n;
  return {1 - 2 * (y * y + z * z), 2 * (x * y - w * z),     2 * (x * z + w * y),
          2 * (x * y + w * z),     1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
          2 * (x * z - w * y),     2 * (y * z + w * x),     1 - 2 * (x * x + y * y)};
}

Quat matrix_to_quaternion(const Mat3& R) {
  // 4 w^2, 4 x^2, 4 y^2, 4 z^2 from the diagonal; row i below is 4 q_i (w, x, y, z), so the row
  // of the largest component divided by 4 |q_i| is well conditioned.
  const double sq[4] = {1 + R[0] + R[4] + R[8], 1 + R[0] - R[4] - R[8], 1 - R[0] + R[4] - R[8],
                        1 - R[0] - R[4] + R[8]};
  const double d21 = R[7] - R[5], d02 = R[2] - R[6], d10 = R[3] - R[1];
  const double s10 = R[3] + R[1], s02 = R[2] + R[6], s21 = R[7] + R[5];
  const double rows[4][4] = {
      {sq[0], d21, d02, d10}, {d21, sq[1], s10, s02}, {d02, s10, sq[2], s21}, {d10, s02, s21, sq[3]}};
  const int best = int(std::max_element(sq, sq + 4) - sq);
  const double denominator = 2 * std::sqrt(std::max(sq[best], 1e-12));
  Quat q{rows[best][0] / denominator, rows[best][1] / denominator, rows[best][2] / denominator,
         rows[best][3] / denominator};
  const double n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  const double sign = q[0] < 0 ? -1.0 : 1.0;
  for (double& v : q) v *= sign / n;
  return q;
}

Quat slerp(const Quat& a_in, const Quat& b_in, double u) {
  auto normalised = [](const Quat& q) {
    const double n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    return Quat{q[0] / n, q[1] / n, q[2] / n, q[3] / n};
  };
  const Quat a = normalised(a_in);
  Quat b = normalised(b_in);
  double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
  if (d < 0) {  // q and -q are the same rotation: take the one on a's side
    for (double& v : b) v = -v;
    d = -d;
  }
  double wa = 1 - u, wb = u;  // nearly equal: linear, off by O(1 - d) only
  if (d <= 1 - 1e-12) {
    const double theta = std::acos(std::clamp(d, -1.0, 1.0)), s = std::sin(theta);
    wa = std::sin((1 - u) * theta) / s;
    wb = std::sin(u * theta) / s;
  }
  return normalised(
      {wa * a[0] + wb * b[0], wa * a[1] + wb * b[1], wa * a[2] + wb * b[2], wa * a[3] + wb * b[3]});
}

void interpolate_poses(const Quat* qa, const Vec3* pa, const Quat* qb, const Vec3* pb, int n, double u,
                       Quat* q, Vec3* p) {
  for (int i = 0; i < n; ++i) {
    q[i] = slerp(qa[i], qb[i], u);
    p[i] = add(pa[i], scale(sub(pb[i], pa[i]), u));
  }
}

Mat3 sixd_to_matrix(const double* d6) {
  auto unit = [](const Vec3& v) { return scale(v, 1 / std::max(norm(v), 1e-12)); };
  const Vec3 b1 = unit({d6[0], d6[1], d6[2]});
  const Vec3 a2{d6[3], d6[4], d6[5]};
  const Vec3 b2 = unit(sub(a2, scale(b1, dot(b1, a2))));
  const Vec3 b3 = cross(b1, b2);
  return {b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2]};  // columns b1 b2 b3
}

void matrix_to_6d(const Mat3& R, double* d6) {
  for (int i = 0; i < 3; ++i) {
    d6[i] = R[i * 3];
    d6[3 + i] = R[i * 3 + 1];
  }
}

}  // namespace sage::engine
