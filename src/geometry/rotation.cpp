#include "geometry/rotation.h"

#include <cmath>

#include "sage/error.h"

namespace sage::geo {

namespace {

// Below this squared angle the closed forms lose precision (and sqrt has an infinite
// derivative at 0), so Taylor series are used; their truncation error is far below float64 eps.
constexpr double kSmallAngleSq = 1e-6;

void require_last_dims(const at::Tensor& t, std::initializer_list<int64_t> dims, const char* function,
                       const char* expected) {
  if (!t.defined()) fail(function, std::string("expected a tensor of shape ") + expected);
  const int64_t n = static_cast<int64_t>(dims.size());
  bool ok = t.dim() >= n;
  int64_t i = 0;
  for (int64_t d : dims) {
    if (!ok) break;
    ok = t.size(t.dim() - n + i) == d;
    ++i;
  }
  if (!ok) fail(function, std::string("expected shape ") + expected + ", got " + c10::str(t.sizes()));
  if (!at::isFloatingType(t.scalar_type()))
    fail(function, "expected a floating-point tensor, got " + std::string(c10::toString(t.scalar_type())));
}

// Replaces values where `small` holds by 1 so that sqrt/division stay finite on both branches of
// a torch::where (the unused branch must not produce inf/NaN, or its zero gradient becomes NaN).
at::Tensor safe(const at::Tensor& x, const at::Tensor& small) {
  return at::where(small, at::ones_like(x), x);
}

at::Tensor skew(const at::Tensor& v) {  // (...,3) -> (...,3,3), skew(v) w = v x w
  auto x = v.select(-1, 0), y = v.select(-1, 1), z = v.select(-1, 2);
  auto o = at::zeros_like(x);
  return at::stack({o, -z, y, z, o, -x, -y, x, o}, -1).unflatten(-1, {3, 3});
}

int axis_index(char c, const std::string& order) {
  switch (c) {
    case 'X':
    case 'x': return 0;
    case 'Y':
    case 'y': return 1;
    case 'Z':
    case 'z': return 2;
    default: fail("euler order '" + order + "'", "expected axes X, Y or Z");
  }
}

// Rotation by `angle` (radians, any shape) about coordinate axis `axis`, shape (...,3,3).
at::Tensor elementary_rotation(int axis, const at::Tensor& angle) {
  auto c = at::cos(angle), s = at::sin(angle);
  auto o = at::zeros_like(angle), l = at::ones_like(angle);
  std::vector<at::Tensor> m;
  if (axis == 0)
    m = {l, o, o, o, c, -s, o, s, c};
  else if (axis == 1)
    m = {c, o, s, o, l, o, -s, o, c};
  else
    m = {c, -s, o, s, c, o, o, o, l};
  return at::stack(m, -1).unflatten(-1, {3, 3});
}

}  // namespace

at::Tensor normalize(const at::Tensor& v, double eps) {
  return v * at::rsqrt(at::clamp_min((v * v).sum(-1, true), eps * eps));
}

at::Tensor axis_angle_to_matrix(const at::Tensor& aa) {
  require_last_dims(aa, {3}, "axis_angle_to_matrix", "(...,3)");
  // Rodrigues on the unnormalised axis: R = I + a(t) K + b(t) K^2, K = skew(aa),
  // a = sin(t)/t, b = (1 - cos t)/t^2.
  auto t2 = (aa * aa).sum(-1);
  auto small = t2 < kSmallAngleSq;
  auto t2s = safe(t2, small);
  auto t = at::sqrt(t2s);
  auto a = at::where(small, 1 - t2 / 6 + t2 * t2 / 120, at::sin(t) / t);
  auto b = at::where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - at::cos(t)) / t2s);
  auto K = skew(aa);
  auto eye = at::eye(3, aa.options()).expand(K.sizes());
  return eye + a.unsqueeze(-1).unsqueeze(-1) * K + b.unsqueeze(-1).unsqueeze(-1) * at::matmul(K, K);
}

at::Tensor axis_angle_to_quaternion(const at::Tensor& aa) {
  require_last_dims(aa, {3}, "axis_angle_to_quaternion", "(...,3)");
  auto t2 = (aa * aa).sum(-1, true);
  auto small = t2 < kSmallAngleSq;
  auto t = at::sqrt(safe(t2, small));
  // sin(t/2)/t and cos(t/2) with their series near 0.
  auto k = at::where(small, 0.5 - t2 / 48 + t2 * t2 / 3840, at::sin(t / 2) / t);
  auto w = at::where(small, 1 - t2 / 8 + t2 * t2 / 384, at::cos(t / 2));
  return at::cat({w, aa * k}, -1);
}

at::Tensor quaternion_to_axis_angle(const at::Tensor& q_in) {
  require_last_dims(q_in, {4}, "quaternion_to_axis_angle", "(...,4)");
  auto q = normalize(q_in);
  // q and -q are the same rotation; w >= 0 gives the angle in [0, pi].
  q = q * at::where(q.narrow(-1, 0, 1) < 0, -at::ones_like(q.narrow(-1, 0, 1)),
                    at::ones_like(q.narrow(-1, 0, 1)));
  auto w = q.narrow(-1, 0, 1), v = q.narrow(-1, 1, 3);
  auto s2 = (v * v).sum(-1, true);
  auto small = s2 < kSmallAngleSq;
  auto s = at::sqrt(safe(s2, small));
  // angle / s = 2 atan2(s, w) / s; near s = 0 (then w ~ 1) its series in s^2 / w^2.
  auto w3 = w * w * w;
  auto ratio =
      at::where(small, 2 / w - 2 * s2 / (3 * w3) + 2 * s2 * s2 / (5 * w3 * w * w), 2 * at::atan2(s, w) / s);
  return v * ratio;
}

at::Tensor quaternion_to_matrix(const at::Tensor& q_in) {
  require_last_dims(q_in, {4}, "quaternion_to_matrix", "(...,4)");
  auto q = normalize(q_in);
  auto w = q.select(-1, 0), x = q.select(-1, 1), y = q.select(-1, 2), z = q.select(-1, 3);
  return at::stack({1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y), 2 * (x * y + w * z),
                    1 - 2 * (x * x + z * z), 2 * (y * z - w * x), 2 * (x * z - w * y), 2 * (y * z + w * x),
                    1 - 2 * (x * x + y * y)},
                   -1)
      .unflatten(-1, {3, 3});
}

at::Tensor matrix_to_quaternion(const at::Tensor& R) {
  require_last_dims(R, {3, 3}, "matrix_to_quaternion", "(...,3,3)");
  auto m = [&](int i, int j) { return R.select(-2, i).select(-1, j); };
  auto m00 = m(0, 0), m11 = m(1, 1), m22 = m(2, 2);
  // 4 w^2, 4 x^2, 4 y^2, 4 z^2 from the diagonal; each row below equals 4 q_i * (w, x, y, z), so
  // dividing the row of the largest component by 4 |q_i| is well conditioned everywhere
  // (Shepperd's method), near 0 and near pi alike.
  auto sq =
      at::stack({1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22}, -1);
  auto d21 = m(2, 1) - m(1, 2), d02 = m(0, 2) - m(2, 0), d10 = m(1, 0) - m(0, 1);
  auto s10 = m(1, 0) + m(0, 1), s02 = m(0, 2) + m(2, 0), s21 = m(2, 1) + m(1, 2);
  auto rows = at::stack(
      {at::stack({sq.select(-1, 0), d21, d02, d10}, -1), at::stack({d21, sq.select(-1, 1), s10, s02}, -1),
       at::stack({d02, s10, sq.select(-1, 2), s21}, -1), at::stack({d10, s02, s21, sq.select(-1, 3)}, -1)},
      -2);                          // (...,4,4)
  auto best = sq.argmax(-1, true);  // (...,1)
  auto index_sizes = rows.sizes().vec();
  index_sizes[index_sizes.size() - 2] = 1;
  auto row = at::gather(rows, -2, best.unsqueeze(-1).expand(index_sizes)).squeeze(-2);
  auto denom = at::gather(sq, -1, best);
  auto q = row / (2 * at::sqrt(at::clamp_min(denom, 1e-12)));
  q = normalize(q);
  auto w = q.narrow(-1, 0, 1);
  return q * at::where(w < 0, -at::ones_like(w), at::ones_like(w));
}

at::Tensor matrix_to_axis_angle(const at::Tensor& R) {
  return quaternion_to_axis_angle(matrix_to_quaternion(R));
}

at::Tensor matrix_to_6d(const at::Tensor& R) {
  require_last_dims(R, {3, 3}, "matrix_to_6d", "(...,3,3)");
  return at::cat({R.select(-1, 0), R.select(-1, 1)}, -1);
}

at::Tensor sixd_to_matrix(const at::Tensor& d6) {
  require_last_dims(d6, {6}, "sixd_to_matrix", "(...,6)");
  auto b1 = normalize(d6.narrow(-1, 0, 3));
  auto a2 = d6.narrow(-1, 3, 3);
  auto b2 = normalize(a2 - (b1 * a2).sum(-1, true) * b1);
  auto b3 = at::cross(b1, b2, -1);
  return at::stack({b1, b2, b3}, -1);
}

at::Tensor axis_angle_to_6d(const at::Tensor& aa) { return matrix_to_6d(axis_angle_to_matrix(aa)); }

at::Tensor sixd_to_axis_angle(const at::Tensor& d6) { return matrix_to_axis_angle(sixd_to_matrix(d6)); }

at::Tensor euler_to_matrix(const at::Tensor& angles_deg, const std::string& order) {
  if (order.empty()) fail("euler order ''", "expected one to three axes such as \"ZXY\"");
  require_last_dims(angles_deg, {static_cast<int64_t>(order.size())}, "euler_to_matrix",
                    ("(...," + std::to_string(order.size()) + ") for order " + order).c_str());
  auto rad = angles_deg * (M_PI / 180.0);
  at::Tensor R;
  for (size_t i = 0; i < order.size(); ++i) {
    auto Ri = elementary_rotation(axis_index(order[i], order), rad.select(-1, int64_t(i)));
    R = R.defined() ? at::matmul(R, Ri) : Ri;
  }
  return R;
}

at::Tensor matrix_to_euler(const at::Tensor& R, const std::string& order) {
  require_last_dims(R, {3, 3}, "matrix_to_euler", "(...,3,3)");
  if (order.size() != 3) fail("euler order '" + order + "'", "expected three distinct axes");
  const int i = axis_index(order[0], order), j = axis_index(order[1], order), k = axis_index(order[2], order);
  if (i == j || j == k || i == k) fail("euler order '" + order + "'", "expected three distinct axes");
  // R = R_i(a) R_j(b) R_k(c): R[i][k] = s sin b with s = +1 for cyclic orders (XYZ, YZX, ZXY).
  const double s = ((j - i + 3) % 3 == 1) ? 1.0 : -1.0;
  auto m = [&](int r, int c) { return R.select(-2, r).select(-1, c); };
  auto cos_b = at::sqrt(at::clamp_min(m(i, i) * m(i, i) + m(i, j) * m(i, j), 1e-30));
  auto b = at::atan2(s * m(i, k), cos_b);
  auto a = at::atan2(-s * m(j, k), m(k, k));
  auto c = at::atan2(-s * m(i, j), m(i, i));
  // Gimbal lock (cos b ~ 0): only a + c or a - c is defined; take c = 0 and read a from
  // R e_j = R_i(a) e_j.
  const double lock = R.scalar_type() == at::kDouble ? 1e-10 : 1e-5;
  auto locked = cos_b < lock;
  a = at::where(locked, at::atan2(s * m(k, j), m(j, j)), a);
  c = at::where(locked, at::zeros_like(c), c);
  return at::stack({a, b, c}, -1) * (180.0 / M_PI);
}

at::Tensor rotation_change(const at::Tensor& R) {
  require_last_dims(R, {3, 3}, "rotation_change", "(T,...,3,3)");
  if (R.dim() < 3) fail("rotation_change", "expected shape (T,...,3,3) with a time dimension");
  const int64_t T = R.size(0);
  if (T == 0) return R.clone();
  auto first = at::eye(3, R.options()).expand(R[0].sizes()).unsqueeze(0);
  auto rest = at::matmul(R.narrow(0, 0, T - 1).transpose(-1, -2), R.narrow(0, 1, T - 1));
  return at::cat({first, rest}, 0);
}

at::Tensor quaternion_slerp(const at::Tensor& q0_in, const at::Tensor& q1_in, const at::Tensor& u) {
  require_last_dims(q0_in, {4}, "quaternion_slerp", "(...,4)");
  require_last_dims(q1_in, {4}, "quaternion_slerp", "(...,4)");
  auto q0 = normalize(q0_in), q1 = normalize(q1_in);
  auto dot = (q0 * q1).sum(-1, true);
  // Shortest path: q1 and -q1 are the same rotation; take the one on q0's side.
  auto flip = dot < 0;
  q1 = at::where(flip, -q1, q1);
  dot = at::where(flip, -dot, dot);
  auto uu = u.to(q0.options()).unsqueeze(-1);
  // Nearly equal quaternions: the sin ratio tends to 0/0; linear interpolation is then off by
  // O(1 - dot) only.
  auto close = dot > 1 - (q0.scalar_type() == at::kDouble ? 1e-12 : 1e-6);
  auto theta = at::acos(at::clamp(at::where(close, at::zeros_like(dot), dot), -1, 1));
  auto sin_theta = at::sin(theta);
  auto w0 = at::where(close, 1 - uu, at::sin((1 - uu) * theta) / sin_theta);
  auto w1 = at::where(close, uu, at::sin(uu * theta) / sin_theta);
  return normalize(w0 * q0 + w1 * q1);
}

}  // namespace sage::geo
