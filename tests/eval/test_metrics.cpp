#include <gtest/gtest.h>

#include <cmath>
#include <map>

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

// A body whose joints all stand 1 m up but the feet: ankles and toes at `height`, every one
// moving along x at `speed` m/s. (T,22,3) float64.
at::Tensor feet_at(int64_t T, double height, double speed = 0.0) {
  auto p = at::zeros({T, 22, 3}, at::kDouble);
  p.select(2, 2).fill_(1.0);
  auto x = (at::arange(T, at::kDouble) * (speed / kFps)).view({T, 1});
  for (int j : {kLeftAnkle, kRightAnkle, kLeftToe, kRightToe}) {
    p.select(1, j).select(1, 2).fill_(height);
    p.select(1, j).select(1, 0).copy_(x.view({T}));
  }
  return p;
}

TEST(FootMetrics, StandingFeetDoNotSkate) {
  auto p = feet_at(30, 0.0);
  EXPECT_DOUBLE_EQ(foot_skate_cm_s(p, kFps, 0.0), 0.0);
  auto contacts = foot_contacts(p, kFps, 0.0);
  ASSERT_EQ(contacts.sizes(), (std::vector<int64_t>{29, 2}));
  EXPECT_TRUE(contacts.all().item<bool>());
}

TEST(FootMetrics, SlidingOnTheFloorSkatesAtItsSpeed) {
  // 0.5 m/s at h = 0: weight 2 - 2^0 = 1 on each of the T-1 steps, divided by T frames.
  const int64_t T = 30;
  EXPECT_NEAR(foot_skate_cm_s(feet_at(T, 0.0, 0.5), kFps, 0.0), 50.0 * (T - 1) / T, 1e-9);
  // one toe alone, at half its threshold: weight 2 - sqrt(2), a quarter of the joints
  auto p = feet_at(T, 0.0);
  p.select(1, kLeftToe).select(1, 2).fill_(kToeFloorHeight / 2);
  p.select(1, kLeftToe).select(1, 1).copy_(at::arange(T, at::kDouble) * (0.5 / kFps));  // along y
  EXPECT_NEAR(foot_skate_cm_s(p, kFps, 0.0), 50.0 * (T - 1) / T * (2 - std::sqrt(2.0)) / 4, 1e-9);
  // a vertical motion is no skating
  auto lifted = feet_at(T, 0.0);
  lifted.select(1, kRightAnkle).select(1, 2).copy_(at::arange(T, at::kDouble) * 0.001);
  EXPECT_DOUBLE_EQ(foot_skate_cm_s(lifted, kFps, 0.0), 0.0);
}

TEST(FootMetrics, FeetAboveTheirThresholdsDoNotSkateNorTouch) {
  auto p = feet_at(30, 0.0, 0.5);
  for (int j : {kLeftAnkle, kRightAnkle}) p.select(1, j).select(1, 2).fill_(kAnkleFloorHeight + 0.001);
  for (int j : {kLeftToe, kRightToe}) p.select(1, j).select(1, 2).fill_(kToeFloorHeight + 0.001);
  EXPECT_DOUBLE_EQ(foot_skate_cm_s(p, kFps, 0.0), 0.0);
  EXPECT_FALSE(foot_contacts(feet_at(30, 0.09), kFps, 0.0).any().item<bool>());
}

TEST(FootMetrics, ContactNeedsASlowToeNearTheFloor) {
  const int64_t T = 20;
  EXPECT_FALSE(foot_contacts(feet_at(T, 0.0, 0.25), kFps, 0.0).any().item<bool>());  // too fast
  EXPECT_TRUE(foot_contacts(feet_at(T, 0.0, 0.15), kFps, 0.0).all().item<bool>());
  // the toe raised but the ankle low (a heel strike) counts; only the left foot
  auto p = feet_at(T, 0.2);
  p.select(1, kLeftAnkle).select(1, 2).fill_(0.05);
  auto contacts = foot_contacts(p, kFps, 0.0);
  EXPECT_TRUE(contacts.select(1, 0).all().item<bool>());
  EXPECT_FALSE(contacts.select(1, 1).any().item<bool>());
}

TEST(FootMetrics, HeightsCountFromTheLevelTheTruthsToesRestAt) {
  // toes resting 4.2 cm up (a toe joint above its sole), lifted 30 cm in 5 of 50 frames
  const int64_t T = 50;
  auto gt = feet_at(T, 0.042);
  for (int j : {kLeftAnkle, kRightAnkle}) gt.select(1, j).select(1, 2).fill_(0.12);
  gt.narrow(0, 20, 5).select(1, kLeftToe).select(1, 2).fill_(0.3);
  gt.narrow(0, 20, 5).select(1, kRightToe).select(1, 2).fill_(0.3);
  EXPECT_NEAR(toe_rest_level(gt), 0.042, 1e-12);
  // measured from there, a resting foot touches and a sliding one skates at its speed times
  // the toes' weight 1 and the ankles' 2 - 2^(7.8/8) (the lifted frames 0)
  const auto sliding = gt + at::arange(T, at::kDouble).view({T, 1, 1}) *
                                at::tensor({0.5 / kFps, 0.0, 0.0}, at::kDouble).view({1, 1, 3});
  EXPECT_TRUE(foot_contacts(gt, kFps, 0.042).select(0, 0).all().item<bool>());
  const double steps = T - 1 - 5;  // frames 20-24 start a step in the air
  const double ankle = 2 - std::pow(2.0, 0.078 / kAnkleFloorHeight);
  EXPECT_NEAR(foot_skate_cm_s(sliding, kFps, 0.042), 50.0 * (steps * 1 + (T - 1) * ankle) / 2 / T, 1e-9);
  // compute_metrics takes the truth's level for both: the prediction floating 5 cm over it
  // loses every contact and keeps its height
  auto aa = at::zeros({T, 22, 3}, at::kDouble);
  auto m = compute_metrics(aa, gt, aa, gt + at::tensor({0.0, 0.0, 0.05}, at::kDouble), kFps, "test");
  EXPECT_DOUBLE_EQ(m.pred_contact, 0.0);
  EXPECT_DOUBLE_EQ(m.contact_recall, 0.0);
  EXPECT_NEAR(m.pred_foot_height - m.gt_foot_height, 5.0, 1e-9);
  EXPECT_DOUBLE_EQ(m.gt_contact, 1.0);  // the lifted toes leave the ankles low
  // and a prediction equal to the truth agrees on every contact
  auto same = compute_metrics(aa, gt, aa, gt, kFps, "test");
  EXPECT_DOUBLE_EQ(same.contact_precision, 1.0);
  EXPECT_DOUBLE_EQ(same.contact_recall, 1.0);
  EXPECT_DOUBLE_EQ(same.pred_foot_skate, same.gt_foot_skate);
}

TEST(FootMetrics, ContactPrecisionAndRecallOfALabelPattern) {
  // per frame (left, right): pred claims 5, truth has 4, 3 agree
  auto pred = at::tensor({1, 0, 1, 1, 0, 0, 0, 1, 1, 0}, at::kInt).to(at::kBool).view({5, 2});
  auto truth = at::tensor({1, 0, 0, 1, 1, 0, 0, 1, 0, 0}, at::kInt).to(at::kBool).view({5, 2});
  auto a = contact_agreement(pred, truth);
  EXPECT_DOUBLE_EQ(a.precision, 3.0 / 5);
  EXPECT_DOUBLE_EQ(a.recall, 3.0 / 4);
  auto none = at::zeros({5, 2}, at::kBool);
  EXPECT_DOUBLE_EQ(contact_agreement(none, none).precision, 1.0);
  EXPECT_DOUBLE_EQ(contact_agreement(none, none).recall, 1.0);
  EXPECT_DOUBLE_EQ(contact_agreement(none, truth).precision, 1.0);
  EXPECT_DOUBLE_EQ(contact_agreement(none, truth).recall, 0.0);
  EXPECT_DOUBLE_EQ(contact_agreement(pred, none).precision, 0.0);
  EXPECT_DOUBLE_EQ(contact_agreement(pred, none).recall, 1.0);
}

TEST(FootMetrics, BodyUnderTheFloorPenetratesByItsDepth) {
  // ankles 8 cm above the toes, the whole body 3 cm under the floor: the toes are lowest
  auto p = feet_at(25, 0.0);
  for (int j : {kLeftAnkle, kRightAnkle}) p.select(1, j).select(1, 2).fill_(0.08);
  p.select(2, 2).sub_(0.03);
  auto h = lowest_foot_height(p);
  EXPECT_NEAR(h.penetration_cm, 3.0, 1e-9);
  EXPECT_NEAR(h.mean_cm, -3.0, 1e-9);
  EXPECT_NEAR(h.bob_cm, 0.0, 1e-9);
}

TEST(FootMetrics, BobbingBodyHasItsAnalyticStandardDeviation) {
  // lowest joint at 10 cm + A sin(w t) over 2 whole periods: population std A / sqrt(2)
  const int64_t T = 120;
  const double A = 0.02, w = 2 * M_PI * 1.0;
  auto t = at::arange(T, at::kDouble) / kFps;
  auto p = feet_at(T, 0.0);
  p.select(2, 2).add_((0.10 + A * at::sin(w * t)).view({T, 1}));
  auto h = lowest_foot_height(p);
  EXPECT_NEAR(h.bob_cm, A / std::sqrt(2.0) * 100, 1e-9);
  EXPECT_NEAR(h.mean_cm, 10.0, 1e-9);
  EXPECT_DOUBLE_EQ(h.penetration_cm, 0.0);
}

TEST(FootMetrics, ComputeMetricsReportsBothBodies) {
  // the truth stands still on the floor, the prediction slides 0.5 m/s and floats 2 cm
  const int64_t T = 30;
  auto gt = feet_at(T, 0.0), pred = feet_at(T, 0.02, 0.5);
  auto aa = at::zeros({T, 22, 3}, at::kDouble);
  auto m = compute_metrics(aa, gt, aa, pred, kFps, "test");
  EXPECT_DOUBLE_EQ(m.gt_foot_skate, 0.0);
  // ankles weight 2 - 2^(0.25), toes 2 - 2^(0.5)
  const double weights = (2 - std::pow(2.0, 0.25)) + (2 - std::sqrt(2.0));
  EXPECT_NEAR(m.pred_foot_skate, 50.0 * (T - 1) / T * weights / 2, 1e-9);
  EXPECT_DOUBLE_EQ(m.gt_contact, 1.0);
  EXPECT_DOUBLE_EQ(m.pred_contact, 0.0);
  EXPECT_DOUBLE_EQ(m.contact_precision, 1.0);  // nothing claimed
  EXPECT_DOUBLE_EQ(m.contact_recall, 0.0);
  EXPECT_NEAR(m.pred_foot_height, 2.0, 1e-9);
  EXPECT_NEAR(m.gt_foot_height, 0.0, 1e-12);
  EXPECT_DOUBLE_EQ(m.pred_penetration, 0.0);
  // every foot metric is a field with its unit
  std::map<std::string, std::string> units;
  for (const auto& f : metric_fields()) units[f.key] = f.unit;
  EXPECT_EQ(units.at("pred_foot_skate"), "cm/s");
  EXPECT_EQ(units.at("contact_recall"), "fraction");
  EXPECT_EQ(units.at("gt_float_bob"), "cm");
  EXPECT_EQ(units.at("gt_foot_height"), "cm");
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
