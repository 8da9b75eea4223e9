#include <gtest/gtest.h>

#include <cmath>

#include "eval/metrics.h"
#include "eval_fixtures.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::eval {
namespace {

constexpr double kFps = 60.0;

at::Tensor random_positions(int64_t frames, int64_t seed = 3) {
  auto gen = at::make_generator<at::CPUGeneratorImpl>(seed);
  return at::rand({frames, 22, 3}, gen, at::kDouble);
}

at::Tensor axis_angle_of_joint(int64_t frames, int joint, double angle_deg, int axis) {
  auto aa = at::zeros({frames, 22, 3}, at::kDouble);
  aa.select(1, joint).select(1, axis).fill_(angle_deg * M_PI / 180.0);
  return aa;
}

TEST(Metrics, ConstantOffsetGivesItsPositionError) {
  auto gt = random_positions(30);
  auto offset = at::tensor({0.03, 0.04, 0.0}, at::kDouble);  // 5 cm
  auto pred = gt + offset;
  auto aa = at::zeros({30, 22, 3}, at::kDouble);
  auto m = compute_metrics(aa, gt, aa, pred, kFps, "test");
  EXPECT_NEAR(m.mpjpe, 5.0, 1e-9);
  EXPECT_NEAR(m.handpe, 5.0, 1e-9);
  EXPECT_NEAR(m.upperpe, 5.0, 1e-9);
  EXPECT_NEAR(m.lowerpe, 5.0, 1e-9);
  EXPECT_NEAR(m.rootpe, 5.0, 1e-9);
  EXPECT_NEAR(m.mpjve, 0.0, 1e-9);  // a constant offset moves at the same speed
  EXPECT_NEAR(m.pred_jitter, m.gt_jitter, 1e-6);
  EXPECT_NEAR(m.mpjre, 0.0, 1e-12);
}

TEST(Metrics, GroupsAverageOnlyTheirJoints) {
  auto gt = at::zeros({8, 22, 3}, at::kDouble);
  auto pred = gt.clone();
  pred.select(1, 20).select(1, 0).fill_(0.10);  // left wrist 10 cm off
  pred.select(1, 0).select(1, 2).fill_(0.22);   // root 22 cm off
  auto aa = at::zeros({8, 22, 3}, at::kDouble);
  auto m = compute_metrics(aa, gt, aa, pred, kFps, "test");
  EXPECT_NEAR(m.handpe, 5.0, 1e-9);         // (10 + 0) / 2
  EXPECT_NEAR(m.upperpe, 10.0 / 13, 1e-9);  // wrist is one of 13 upper joints
  EXPECT_NEAR(m.lowerpe, 22.0 / 9, 1e-9);   // root is one of 9 lower joints
  EXPECT_NEAR(m.rootpe, 22.0, 1e-9);
  EXPECT_NEAR(m.mpjpe, 32.0 / 22, 1e-9);
}

TEST(Metrics, CubicTrajectoryHasItsThirdDerivativeAsJitter) {
  // p(t) = c t^3 has a constant third derivative 6c; the third difference is exact for cubics.
  const int64_t T = 40;
  const double c = 0.7;
  auto t = at::arange(T, at::kDouble) / kFps;
  auto p = at::zeros({T, 22, 3}, at::kDouble);
  p.select(2, 1).copy_((c * t * t * t).view({T, 1}).expand({T, 22}));
  EXPECT_NEAR(jitter_m_s3(p, kFps), 6 * c, 1e-6);
}

TEST(Metrics, SinusoidJitterMatchesTheAnalyticThirdDifference) {
  // x(t) = A sin(w t): the forward third difference with step h is
  // 8 A sin^3(w h / 2) sin(w (t + 3h/2) - 3 pi / 2) ... in magnitude 8 A sin^3(wh/2) |cos(w(t+1.5h))|.
  const int64_t T = 120;
  const double A = 0.05, w = 2 * M_PI * 3.0, h = 1.0 / kFps;
  auto t = at::arange(T, at::kDouble) * h;
  auto p = at::zeros({T, 22, 3}, at::kDouble);
  p.select(2, 0).copy_((A * at::sin(w * t)).view({T, 1}).expand({T, 22}));
  double expected = 0;
  for (int64_t k = 0; k + 3 < T; ++k)
    expected += 8 * A * std::pow(std::sin(w * h / 2), 3) * std::abs(std::cos(w * (k * h + 1.5 * h)));
  expected = expected / double(T - 3) * kFps * kFps * kFps;
  EXPECT_NEAR(jitter_m_s3(p, kFps), expected, 1e-6 * expected);
  // and close to the continuous mean A w^3 (2/pi) over whole periods
  EXPECT_NEAR(jitter_m_s3(p, kFps), A * w * w * w * 2 / M_PI, 0.05 * A * w * w * w);
}

TEST(Metrics, ConstantVelocityOffsetGivesItsVelocityError) {
  const int64_t T = 25;
  auto gt = random_positions(T);
  auto v = at::tensor({0.3, 0.0, 0.4}, at::kDouble);  // 0.5 m/s
  auto t = (at::arange(T, at::kDouble) / kFps).view({T, 1, 1});
  auto pred = gt + t * v;
  auto aa = at::zeros({T, 22, 3}, at::kDouble);
  auto m = compute_metrics(aa, gt, aa, pred, kFps, "test");
  EXPECT_NEAR(m.mpjve, 50.0, 1e-8);
}

TEST(Metrics, OneRotatedJointGivesItsRotationError) {
  auto gt = axis_angle_of_joint(10, 5, 0.0, 0);
  auto pred = axis_angle_of_joint(10, 5, 30.0, 0);  // right knee 30 deg about x
  auto pos = at::zeros({10, 22, 3}, at::kDouble);
  auto m = compute_metrics(gt, pos, pred, pos, kFps, "test");
  EXPECT_NEAR(m.mpjre, 30.0 / 63, 1e-9);    // 21 joints x 3 components
  EXPECT_NEAR(m.lowerre, 30.0 / 27, 1e-9);  // 9 lower joints x 3
  EXPECT_NEAR(m.upperre, 0.0, 1e-12);
}

TEST(Metrics, RootRotationIsExcludedFromMpjreButNotFromLowerRe) {
  auto gt = axis_angle_of_joint(6, 0, 0.0, 2);
  auto pred = axis_angle_of_joint(6, 0, 45.0, 2);
  auto pos = at::zeros({6, 22, 3}, at::kDouble);
  auto m = compute_metrics(gt, pos, pred, pos, kFps, "test");
  EXPECT_NEAR(m.mpjre, 0.0, 1e-12);
  EXPECT_NEAR(m.lowerre, 45.0 / 27, 1e-9);
}

TEST(Metrics, AxisAngleDifferenceIsWrappedThroughAMatrix) {
  // 179 deg and -179 deg about z differ by 358 deg componentwise, which is a 2 deg rotation.
  auto gt = axis_angle_of_joint(4, 7, 179.0, 2);
  auto pred = axis_angle_of_joint(4, 7, -179.0, 2);
  EXPECT_NEAR(rotation_error_deg(gt, pred, {7}), 2.0 / 3, 1e-6);
}

TEST(Metrics, HeadPlacementPutsTheHeadOnTheObservation) {
  const int64_t T = 12;
  auto skeleton = sage::test::smpl_like_skeleton();
  auto R = geo::axis_angle_to_matrix(sage::test::smooth_axis_angles(T));
  auto head = at::rand({T, 3}, at::kDouble) * 2;
  auto placed = place_by_head(skeleton, R, head);
  EXPECT_TRUE(at::allclose(placed.select(1, geo::smpl::kHead), head, 1e-12, 1e-12));
  // the body's shape is FK's: only a translation per frame
  auto fk = geo::forward_kinematics(skeleton, R).positions;
  auto rel_placed = placed - placed.select(1, 0).unsqueeze(1);
  auto rel_fk = fk - fk.select(1, 0).unsqueeze(1);
  EXPECT_TRUE(at::allclose(rel_placed, rel_fk, 1e-10, 1e-10));
  // and the root moves with the head: root = head - (fk head - fk root)
  auto expected_root = head - (fk.select(1, 15) - fk.select(1, 0));
  EXPECT_TRUE(at::allclose(placed.select(1, 0), expected_root, 1e-10, 1e-10));
}

TEST(Metrics, AveragesOverSequencesNotFrames) {
  auto short_gt = at::zeros({10, 22, 3}, at::kDouble);
  auto long_gt = at::zeros({100, 22, 3}, at::kDouble);
  auto aa10 = at::zeros({10, 22, 3}, at::kDouble), aa100 = at::zeros({100, 22, 3}, at::kDouble);
  auto a = compute_metrics(aa10, short_gt, aa10, short_gt + 0.01, kFps, "a");
  auto b =
      compute_metrics(aa100, long_gt, aa100, long_gt + at::tensor({0.03, 0.0, 0.0}, at::kDouble), kFps, "b");
  EXPECT_NEAR(a.mpjpe, std::sqrt(3.0), 1e-9);
  EXPECT_NEAR(b.mpjpe, 3.0, 1e-9);
  auto mean = mean_over_sequences({a, b});
  EXPECT_NEAR(mean.mpjpe, (std::sqrt(3.0) + 3.0) / 2, 1e-9);  // frame-weighted would be ~2.88
}

TEST(Metrics, RejectsMismatchedFramesAndTooShortSequences) {
  auto aa = at::zeros({10, 22, 3}, at::kDouble);
  auto pos9 = at::zeros({9, 22, 3}, at::kDouble);
  try {
    compute_metrics(aa, aa, aa, pos9, kFps, "seq.npz");
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("seq.npz: predicted positions: 9 frames, expected 10"),
              std::string::npos)
        << e.what();
  }
  auto aa3 = at::zeros({3, 22, 3}, at::kDouble);
  EXPECT_THROW(compute_metrics(aa3, aa3, aa3, aa3, kFps, "x"), sage::Error);
  auto bad = at::zeros({10, 21, 3}, at::kDouble);
  EXPECT_THROW(compute_metrics(aa, aa, bad, aa, kFps, "x"), sage::Error);
}

}  // namespace
}  // namespace sage::eval
