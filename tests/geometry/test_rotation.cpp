// Rotation conversions: mutual agreement, round trips (float64, random and near-singular angles),
// the 6D and Euler conventions against hand-built matrices, slerp, rotation change, gradients.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "geometry/rotation.h"
#include "sage/error.h"
#include "tensor_test_util.h"

using namespace sage::geo;

namespace {

using sage::test::kF64;

// Random unit axes times angles: uniform in [0, pi), plus near 0 (1e-8..1e-4) and near pi
// (pi - 1e-6 .. pi - 1e-3).
torch::Tensor test_axis_angles(int64_t n_random) {
  torch::manual_seed(7);
  auto axes = torch::randn({n_random + 400, 3}, kF64);
  axes = axes / axes.norm(2, -1, true);
  auto random = torch::rand({n_random}, kF64) * M_PI;
  auto near_zero = torch::pow(10.0, torch::rand({200}, kF64) * 4 - 8);
  auto near_pi = M_PI - torch::pow(10.0, torch::rand({200}, kF64) * 3 - 6);
  auto angles = torch::cat({random, near_zero, near_pi});
  return axes * angles.unsqueeze(-1);
}

using sage::test::elementary;
using sage::test::rot_z;

// Central finite differences of sum(f(x) * weights) against autograd.
void expect_gradient_matches(const std::function<torch::Tensor(const torch::Tensor&)>& f,
                             const torch::Tensor& x0, double tol = 1e-6) {
  auto x = x0.clone().requires_grad_(true);
  auto y = f(x);
  torch::manual_seed(3);
  auto weights = torch::randn(y.sizes(), kF64);
  auto grad = torch::autograd::grad({(y * weights).sum()}, {x})[0];
  ASSERT_TRUE(torch::isfinite(grad).all().item<bool>()) << grad;
  const double h = 1e-6;
  auto flat = x0.reshape(-1);
  for (int64_t i = 0; i < flat.numel(); ++i) {
    auto plus = flat.clone(), minus = flat.clone();
    plus[i] += h;
    minus[i] -= h;
    double fp = (f(plus.view(x0.sizes())) * weights).sum().item<double>();
    double fm = (f(minus.view(x0.sizes())) * weights).sum().item<double>();
    EXPECT_NEAR(grad.reshape(-1)[i].item<double>(), (fp - fm) / (2 * h), tol) << "element " << i;
  }
}

}  // namespace

TEST(Rotation, AxisAngleMatrixRoundTrip) {
  auto aa = test_axis_angles(4000);
  auto R = axis_angle_to_matrix(aa);
  // Orthonormal with det +1.
  auto eye = torch::eye(3, kF64).expand_as(R);
  EXPECT_LT(sage::test::max_abs_diff(torch::matmul(R.transpose(-1, -2), R), eye), 1e-12);
  EXPECT_LT(sage::test::max_abs_diff(torch::linalg::det(R), torch::ones({R.size(0)}, kF64)), 1e-12);
  auto back = matrix_to_axis_angle(R);
  EXPECT_LT(sage::test::max_abs_diff(back, aa), 1e-6);
  // Angle stays in [0, pi].
  EXPECT_LE(back.norm(2, -1).max().item<double>(), M_PI + 1e-12);
}

TEST(Rotation, NearIdentityIsAccurate) {
  auto aa = torch::tensor({1e-8, -2e-8, 3e-9, 1e-5, 0.0, 0.0, 0.0, 0.0, 0.0}, kF64).view({3, 3});
  auto R = axis_angle_to_matrix(aa);
  // R = I + skew(aa) + skew(aa)^2 / 2 to float64 precision; the second-order term is ~1e-17.
  EXPECT_NEAR(R[0][2][1].item<double>(), 1e-8 + -2e-8 * 3e-9 / 2, 1e-22);
  EXPECT_NEAR(R[0][0][2].item<double>(), -2e-8 + 1e-8 * 3e-9 / 2, 1e-22);
  EXPECT_LT(sage::test::max_abs_diff(matrix_to_axis_angle(R), aa), 1e-15);
  EXPECT_TRUE(torch::allclose(R[2], torch::eye(3, kF64)));
}

TEST(Rotation, QuaternionAgreesWithMatrixAndAxisAngle) {
  auto aa = test_axis_angles(4000);
  auto q = axis_angle_to_quaternion(aa);
  EXPECT_LT(sage::test::max_abs_diff(q.norm(2, -1), torch::ones({q.size(0)}, kF64)), 1e-12);
  EXPECT_LT(sage::test::max_abs_diff(quaternion_to_matrix(q), axis_angle_to_matrix(aa)), 1e-12);
  EXPECT_LT(sage::test::max_abs_diff(quaternion_to_axis_angle(q), aa), 1e-6);
  auto q_back = matrix_to_quaternion(axis_angle_to_matrix(aa));
  EXPECT_GE(q_back.select(-1, 0).min().item<double>(), 0.0);
  EXPECT_LT(sage::test::max_abs_diff(q_back, q), 1e-6);  // q has w = cos(angle/2) >= 0 too
  // -q is the same rotation.
  EXPECT_LT(sage::test::max_abs_diff(quaternion_to_axis_angle(-q), aa), 1e-6);
  // Non-unit quaternions are normalised first.
  EXPECT_LT(sage::test::max_abs_diff(quaternion_to_matrix(q * 3.5), quaternion_to_matrix(q)), 1e-12);
}

TEST(Rotation, SixDConventionOnHandMadeMatrix) {
  // 90 degrees about Z: columns (0,1,0), (-1,0,0), (0,0,1).
  auto R = torch::tensor({0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0}, kF64).view({3, 3});
  auto d6 = matrix_to_6d(R);
  EXPECT_TRUE(torch::equal(d6, torch::tensor({0.0, 1.0, 0.0, -1.0, 0.0, 0.0}, kF64)));
  EXPECT_LT(sage::test::max_abs_diff(axis_angle_to_6d(torch::tensor({0.0, 0.0, M_PI / 2}, kF64)), d6), 1e-15);
  EXPECT_LT(sage::test::max_abs_diff(sixd_to_matrix(d6), R), 1e-15);
  // Gram-Schmidt: a scaled first column and a second column leaning on the first.
  auto skewed = torch::tensor({0.0, 2.0, 0.0, -3.0, 5.0, 0.0}, kF64);
  EXPECT_LT(sage::test::max_abs_diff(sixd_to_matrix(skewed), R), 1e-15);
}

TEST(Rotation, SixDRoundTripAndOrthonormalisation) {
  auto aa = test_axis_angles(2000);
  auto R = axis_angle_to_matrix(aa);
  EXPECT_LT(sage::test::max_abs_diff(sixd_to_matrix(matrix_to_6d(R)), R), 1e-12);
  EXPECT_LT(sage::test::max_abs_diff(sixd_to_axis_angle(axis_angle_to_6d(aa)), aa), 1e-6);
  auto noisy = sixd_to_matrix(matrix_to_6d(R) + 0.1 * torch::randn({R.size(0), 6}, kF64));
  auto eye = torch::eye(3, kF64).expand_as(noisy);
  EXPECT_LT(sage::test::max_abs_diff(torch::matmul(noisy.transpose(-1, -2), noisy), eye), 1e-12);
  EXPECT_LT(sage::test::max_abs_diff(torch::linalg::det(noisy), torch::ones({noisy.size(0)}, kF64)), 1e-12);
}

TEST(Rotation, BatchedOverLeadingDimensions) {
  auto aa = test_axis_angles(200).view({-1, 4, 3});  // (150, 4, 3)
  auto R = axis_angle_to_matrix(aa);
  EXPECT_EQ(R.sizes(), torch::IntArrayRef({150, 4, 3, 3}));
  EXPECT_EQ(matrix_to_6d(R).sizes(), torch::IntArrayRef({150, 4, 6}));
  EXPECT_EQ(matrix_to_quaternion(R).sizes(), torch::IntArrayRef({150, 4, 4}));
  EXPECT_LT(sage::test::max_abs_diff(axis_angle_to_matrix(aa.reshape({-1, 3})).view(R.sizes()), R),
            0.0 + 1e-15);
  // Float32 works the same way, to float32 precision.
  EXPECT_LT(sage::test::max_abs_diff(matrix_to_axis_angle(R.to(torch::kFloat)).to(torch::kDouble), aa), 2e-3);
}

TEST(Rotation, EulerAllOrdersAgainstElementaryProducts) {
  const std::vector<std::string> orders = {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"};
  torch::manual_seed(11);
  auto angles = (torch::rand({50, 3}, kF64) * 2 - 1) * torch::tensor({170.0, 80.0, 170.0}, kF64);
  for (const auto& order : orders) {
    auto R = euler_to_matrix(angles, order);
    for (int64_t n = 0; n < angles.size(0); ++n) {
      auto expected = torch::matmul(torch::matmul(elementary(order[0], angles[n][0].item<double>()),
                                                  elementary(order[1], angles[n][1].item<double>())),
                                    elementary(order[2], angles[n][2].item<double>()));
      ASSERT_LT(sage::test::max_abs_diff(R[n], expected), 1e-12) << order << " sample " << n;
    }
    // Away from gimbal lock (|middle angle| < 90) the angles come back exactly.
    EXPECT_LT(sage::test::max_abs_diff(matrix_to_euler(R, order), angles), 1e-9) << order;
  }
}

TEST(Rotation, EulerGimbalLockStillReproducesMatrix) {
  for (const std::string order : {"ZXY", "XYZ", "ZYX"}) {
    auto angles = torch::tensor({{30.0, 90.0, 20.0}, {-40.0, -90.0, 10.0}}, kF64);
    auto R = euler_to_matrix(angles, order);
    auto back = matrix_to_euler(R, order);
    EXPECT_TRUE(torch::isfinite(back).all().item<bool>());
    EXPECT_LT(sage::test::max_abs_diff(euler_to_matrix(back, order), R), 1e-9) << order;
  }
}

TEST(Rotation, EulerRejectsBadOrders) {
  auto angles = torch::zeros({2, 3}, kF64);
  EXPECT_THROW(euler_to_matrix(angles, "XQZ"), sage::Error);
  EXPECT_THROW(euler_to_matrix(angles, "XY"), sage::Error);
  EXPECT_THROW(matrix_to_euler(torch::eye(3, kF64), "XXZ"), sage::Error);
  EXPECT_THROW(axis_angle_to_matrix(torch::zeros({2, 4}, kF64)), sage::Error);
  // Lower-case axes and fewer channels are fine (BVH joints with one or two rotation channels).
  EXPECT_LT(sage::test::max_abs_diff(euler_to_matrix(torch::tensor({90.0}, kF64), "z"), rot_z(M_PI / 2)),
            1e-15);
}

TEST(Rotation, SlerpEndpointsMidpointShortestPath) {
  auto q0 = axis_angle_to_quaternion(torch::tensor({0.0, 0.0, 0.2}, kF64));
  auto q1 = axis_angle_to_quaternion(torch::tensor({0.0, 0.0, 1.4}, kF64));
  auto u = torch::tensor({0.0, 0.5, 1.0}, kF64);
  auto q = quaternion_slerp(q0.expand({3, 4}), q1.expand({3, 4}), u);
  EXPECT_LT(sage::test::max_abs_diff(q[0], q0), 1e-12);
  EXPECT_LT(sage::test::max_abs_diff(q[1], axis_angle_to_quaternion(torch::tensor({0.0, 0.0, 0.8}, kF64))),
            1e-12);
  EXPECT_LT(sage::test::max_abs_diff(q[2], q1), 1e-12);
  // -q1 is the same rotation: the midpoint must not take the long way round.
  auto mid = quaternion_slerp(q0, -q1, torch::tensor(0.5, kF64));
  EXPECT_LT(sage::test::max_abs_diff(quaternion_to_axis_angle(mid), torch::tensor({0.0, 0.0, 0.8}, kF64)),
            1e-12);
  // Equal inputs stay put (no 0/0).
  auto same = quaternion_slerp(q0, q0, torch::tensor(0.3, kF64));
  EXPECT_LT(sage::test::max_abs_diff(same, q0), 1e-12);
  // A quarter of the way between +170 and -170 degrees about X crosses 180, not 0.
  auto a = axis_angle_to_quaternion(torch::tensor({170.0 * M_PI / 180, 0.0, 0.0}, kF64));
  auto b = axis_angle_to_quaternion(torch::tensor({-170.0 * M_PI / 180, 0.0, 0.0}, kF64));
  auto r = quaternion_to_matrix(quaternion_slerp(a, b, torch::tensor(0.25, kF64)));
  EXPECT_LT(sage::test::max_abs_diff(r, elementary('X', 175.0)), 1e-12);
}

TEST(Rotation, RotationChange) {
  auto aa = test_axis_angles(40).view({-1, 2, 3});  // (T=320, 2 joints, 3)
  auto R = axis_angle_to_matrix(aa);
  auto d = rotation_change(R);
  EXPECT_EQ(d.sizes(), R.sizes());
  EXPECT_LT(sage::test::max_abs_diff(d[0], torch::eye(3, kF64).expand({2, 3, 3})), 0.0 + 1e-15);
  // R_{t-1} * change_t = R_t.
  EXPECT_LT(
      sage::test::max_abs_diff(torch::matmul(R.narrow(0, 0, R.size(0) - 1), d.narrow(0, 1, R.size(0) - 1)),
                               R.narrow(0, 1, R.size(0) - 1)),
      1e-12);
  auto two = torch::stack({rot_z(0.3), rot_z(1.0)});
  EXPECT_LT(sage::test::max_abs_diff(rotation_change(two)[1], rot_z(0.7)), 1e-12);
}

TEST(Rotation, GradientsAreFiniteAndMatchFiniteDifferences) {
  auto samples = torch::tensor(
      {{0.3, -0.5, 0.8}, {1e-7, 2e-7, -1e-7}, {0.0, 0.0, 0.0}, {0.0, M_PI - 1e-3, 0.0}, {2.0, 1.0, -0.5}},
      kF64);
  expect_gradient_matches([](const torch::Tensor& x) { return axis_angle_to_matrix(x); }, samples);
  expect_gradient_matches([](const torch::Tensor& x) { return axis_angle_to_quaternion(x); }, samples);
  // Through a matrix: the round trip is the identity map, so its Jacobian is I.
  expect_gradient_matches(
      [](const torch::Tensor& x) { return matrix_to_axis_angle(axis_angle_to_matrix(x)); },
      samples.narrow(0, 0, 3));
  expect_gradient_matches([](const torch::Tensor& x) { return matrix_to_axis_angle(x); },
                          axis_angle_to_matrix(samples));
  expect_gradient_matches([](const torch::Tensor& x) { return matrix_to_quaternion(x); },
                          axis_angle_to_matrix(samples));
  expect_gradient_matches([](const torch::Tensor& x) { return quaternion_to_axis_angle(x); },
                          axis_angle_to_quaternion(samples));
  expect_gradient_matches([](const torch::Tensor& x) { return sixd_to_matrix(x); },
                          axis_angle_to_6d(samples) + 0.05);
  expect_gradient_matches([](const torch::Tensor& x) { return euler_to_matrix(x, "ZXY"); },
                          torch::tensor({{10.0, -20.0, 30.0}, {0.0, 0.0, 0.0}}, kF64), 1e-5);
  expect_gradient_matches([](const torch::Tensor& x) { return matrix_to_euler(x, "ZYX"); },
                          euler_to_matrix(torch::tensor({{10.0, -20.0, 30.0}}, kF64), "ZYX"), 1e-4);
  auto q1 = axis_angle_to_quaternion(torch::tensor({{0.1, 0.2, 0.3}}, kF64));
  expect_gradient_matches(
      [&](const torch::Tensor& x) { return quaternion_slerp(x, q1, torch::tensor({0.3}, kF64)); },
      axis_angle_to_quaternion(torch::tensor({{0.5, -0.2, 0.1}}, kF64)));
  // At the identity the Jacobian of axis_angle_to_matrix is the skew basis.
  auto zero = torch::zeros({3}, kF64).requires_grad_(true);
  auto R = axis_angle_to_matrix(zero);
  auto g = torch::autograd::grad({R[2][1] - R[1][2]}, {zero})[0];
  EXPECT_LT(sage::test::max_abs_diff(g, torch::tensor({2.0, 0.0, 0.0}, kF64)), 1e-15);
  // And matrix_to_axis_angle at exactly the identity has a finite gradient too.
  auto eye = torch::eye(3, kF64).requires_grad_(true);
  auto ge = torch::autograd::grad({matrix_to_axis_angle(eye).sum()}, {eye})[0];
  EXPECT_TRUE(torch::isfinite(ge).all().item<bool>());
  // So is it at exactly 180 degrees, where the axis sign flips.
  auto half_turn = axis_angle_to_matrix(torch::tensor({0.0, M_PI, 0.0}, kF64)).requires_grad_(true);
  auto gh = torch::autograd::grad({matrix_to_axis_angle(half_turn).sum()}, {half_turn})[0];
  EXPECT_TRUE(torch::isfinite(gh).all().item<bool>());
}

TEST(Rotation, RunsOnCudaWhenAvailable) {
  if (!torch::cuda::is_available()) GTEST_SKIP() << "no CUDA device";
  auto aa = test_axis_angles(100);
  auto cuda = aa.to(torch::kCUDA);
  EXPECT_LT(sage::test::max_abs_diff(matrix_to_axis_angle(axis_angle_to_matrix(cuda)).cpu(), aa), 1e-6);
  EXPECT_LT(sage::test::max_abs_diff(sixd_to_matrix(axis_angle_to_6d(cuda)).cpu(), axis_angle_to_matrix(aa)),
            1e-12);
  EXPECT_LT(sage::test::max_abs_diff(matrix_to_euler(euler_to_matrix(cuda * 20, "ZXY"), "ZXY").cpu(),
                                     matrix_to_euler(euler_to_matrix(aa * 20, "ZXY"), "ZXY")),
            1e-9);
  auto q = axis_angle_to_quaternion(cuda);
  EXPECT_EQ(
      quaternion_slerp(q, q.flip(0), torch::full({q.size(0)}, 0.5, kF64).to(torch::kCUDA)).device().type(),
      torch::kCUDA);
  EXPECT_EQ(rotation_change(axis_angle_to_matrix(cuda)).device().type(), torch::kCUDA);
}
