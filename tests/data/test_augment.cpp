// The spine bend and the crouch (data/augment.h) on an upright hand-built body with known answers.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "data/augment.h"
#include "data/sequence.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"
#include "tensor_test_util.h"

namespace {

using namespace sage;

// An upright body, z up, whose left hip lies at -x of its right: it faces +y (left x up).
// Spine1-3, neck and head stack on the pelvis 0.1 m apart.
geo::Skeleton upright_body() {
  auto rest = at::zeros({22, 3}, at::kDouble);
  auto put = [&](int j, double x, double y, double z) { rest[j] = at::tensor({x, y, z}, at::kDouble); };
  put(0, 0, 0, 1.0);
  put(1, -0.1, 0, 0.9), put(2, 0.1, 0, 0.9);
  put(3, 0, 0, 1.1), put(6, 0, 0, 1.2), put(9, 0, 0, 1.3), put(12, 0, 0, 1.4), put(15, 0, 0, 1.5);
  put(4, -0.1, 0, 0.5), put(5, 0.1, 0, 0.5), put(7, -0.1, 0, 0.1), put(8, 0.1, 0, 0.1);
  put(10, -0.1, 0.1, 0.0), put(11, 0.1, 0.1, 0.0);
  put(13, -0.1, 0, 1.35), put(14, 0.1, 0, 1.35), put(16, -0.2, 0, 1.35), put(17, 0.2, 0, 1.35);
  put(18, -0.45, 0, 1.35), put(19, 0.45, 0, 1.35), put(20, -0.7, 0, 1.35), put(21, 0.7, 0, 1.35);
  return geo::smpl::skeleton_from_rest_joints(rest);
}

using sage::test::elementary;
using sage::test::rot_z;

// T frames standing still, the whole body turned by `yaw` about z, at `offset`.
data::PreparedSequence standing(int T, double yaw) {
  auto local = at::eye(3, at::kDouble).repeat({T, 22, 1, 1});
  local.select(1, 0).copy_(rot_z(yaw).expand({T, 3, 3}));
  auto trans = at::tensor({0.5, -2.0, 0.0}, at::kDouble).repeat({T, 1});
  return data::build_sequence(local, trans, upright_body(), 60.0, false);
}

at::Tensor head_rotations(const data::PreparedSequence& s) {
  return s.head_transform.narrow(1, 0, 3).narrow(2, 0, 3).to(at::kDouble);
}

TEST(SpineBend, BendsForwardAboutTheHipAxisWhateverTheHeading) {
  for (double yaw : {0.0, 1.2, -2.5}) {
    auto seq = standing(4, yaw);
    data::SpineBend bend;
    bend.spine_degrees = 30;
    auto bent = data::bend_spine(seq, bend);
    ASSERT_EQ(bent.num_frames(), 4);
    const auto forward = at::tensor({-std::sin(yaw), std::cos(yaw), 0.0}, at::kDouble);
    auto moved = (bent.joints_world - seq.joints_world).to(at::kDouble);
    // Spine1 is at the pelvis + 0.1 m; the head 0.4 m above spine1's rest pivot: each spine joint
    // turns 10 degrees, so the head moves forward by 0.1 sin 10 + 0.1 sin 20 + 0.2 sin 30.
    const double pi = M_PI;
    const double expected = 0.1 * std::sin(pi / 18) + 0.1 * std::sin(pi / 9) + 0.2 * std::sin(pi / 6);
    EXPECT_NEAR(moved[2][15].dot(forward).item<double>(), expected, 1e-6) << "yaw " << yaw;
    EXPECT_NEAR(moved[2][15][2].item<double>(),
                0.1 * (std::cos(pi / 18) - 1) + 0.1 * (std::cos(pi / 9) - 1) + 0.2 * (std::cos(pi / 6) - 1),
                1e-6);
    // Sideways nothing moves; below the spine nothing moves at all.
    const auto across = at::tensor({std::cos(yaw), std::sin(yaw), 0.0}, at::kDouble);
    EXPECT_NEAR(moved[2][15].dot(across).item<double>(), 0.0, 1e-6);
    for (int j : {0, 1, 2, 4, 5, 7, 8, 10, 11})
      EXPECT_LT(moved[2][j].abs().max().item<double>(), 1e-6) << "joint " << j;
    // The head turned forward with the chest: 30 degrees about the hip axis.
    auto turn = at::matmul(head_rotations(bent)[2], head_rotations(seq)[2].transpose(0, 1));
    EXPECT_NEAR(geo::matrix_to_axis_angle(turn).norm().item<double>(), pi / 6, 1e-6);
    // The sparse input follows the bent body: head position and rotation.
    EXPECT_TRUE(at::allclose(bent.sparse.narrow(1, 36, 3).to(at::kDouble),
                             bent.joints_world.select(1, 15).to(at::kDouble), 1e-5, 1e-6));
  }
}

TEST(SpineBend, TheNeckBendsOnTopAndTheHeadCanKeepTheGaze) {
  auto seq = standing(3, 0.7);
  const auto forward = at::tensor({-std::sin(0.7), std::cos(0.7), 0.0}, at::kDouble);
  data::SpineBend bend;
  bend.spine_degrees = 15;
  bend.neck_degrees = 9;
  bend.head_share = 1;
  auto bent = data::bend_spine(seq, bend);
  EXPECT_TRUE(at::allclose(head_rotations(bent), head_rotations(seq), 1e-5, 1e-6));
  // The neck-to-head bone (0.1 m) leans 15 + 9 degrees forward; the neck itself 15.
  auto lean = [&](const data::PreparedSequence& s) {
    auto bone = (s.joints_world[1][15] - s.joints_world[1][12]).to(at::kDouble);
    return std::atan2(bone.dot(forward).item<double>(), bone[2].item<double>()) * 180 / M_PI;
  };
  EXPECT_NEAR(lean(bent), 24.0, 1e-4);
  // Half a share turns the head half way back.
  bend.head_share = 0.5;
  auto half = data::bend_spine(seq, bend);
  auto turn = at::matmul(head_rotations(half)[1], head_rotations(seq)[1].transpose(0, 1));
  EXPECT_NEAR(geo::matrix_to_axis_angle(turn).norm().item<double>(), 12 * M_PI / 180, 1e-5);
  EXPECT_NEAR(lean(half), 24.0, 1e-4);
  // The arms hang on the chest: they move with it whatever the head does.
  EXPECT_GT((bent.joints_world[1][20] - seq.joints_world[1][20]).norm().item<double>(), 0.02);
}

TEST(SpineBend, NoBendChangesNothingAndBadBendsAreRefused) {
  auto seq = standing(3, 0.3);
  auto same = data::bend_spine(seq, data::SpineBend{});
  EXPECT_TRUE(at::allclose(same.rotation_local, seq.rotation_local, 1e-6, 1e-6));
  EXPECT_TRUE(at::allclose(same.sparse, seq.sparse, 1e-6, 1e-6));
  try {
    data::bend_spine(seq, data::SpineBend{120, 0, 0});
    FAIL() << "a 120 degree bend was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("at most 90 degrees"), std::string::npos) << e.what();
  }
  try {
    data::bend_spine(seq, data::SpineBend{20, 0, 1.5});
    FAIL() << "a head share of 1.5 was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("head share in [0, 1]"), std::string::npos) << e.what();
  }
}

// Global rotations (T,22,3,3) of a prepared sequence, by FK of its stored local rotations.
at::Tensor global_rotations(const data::PreparedSequence& s) {
  const int64_t T = s.num_frames();
  auto local = geo::sixd_to_matrix(s.rotation_local.to(at::kDouble).reshape({T, 22, 6}));
  return geo::forward_kinematics(s.skeleton, local, s.trans.to(at::kDouble)).global_rotations;
}

TEST(Crouch, TheBodySinksOnBentKneesAndTheFeetStay) {
  for (double yaw : {0.0, 1.2, -2.5}) {
    auto seq = standing(3, yaw);
    auto low = data::crouch(seq, 0.05);
    ASSERT_EQ(low.num_frames(), 3);
    auto moved = (low.joints_world - seq.joints_world).to(at::kDouble);
    // Ankles and toes stay, and so do the ankles' global rotations.
    for (int j : {7, 8, 10, 11}) EXPECT_LT(moved[1][j].abs().max().item<double>(), 1e-6) << "joint " << j;
    auto turn =
        at::matmul(global_rotations(low).select(1, 7), global_rotations(seq).select(1, 7).transpose(1, 2));
    EXPECT_LT((turn - at::eye(3, at::kDouble)).abs().max().item<double>(), 1e-6);
    // Everything above the legs sinks 5 cm, unturned.
    const auto down = at::tensor({0.0, 0.0, -0.05}, at::kDouble);
    for (int j : {0, 1, 2, 3, 6, 9, 12, 15, 16, 20, 21})
      EXPECT_LT((moved[1][j] - down).abs().max().item<double>(), 1e-6) << "joint " << j;
    EXPECT_TRUE(at::allclose(head_rotations(low), head_rotations(seq), 1e-5, 1e-6));
    // Each knee folds forward: thigh and shank 0.4 m over a hip-to-ankle span of 0.75 m put it
    // sqrt(0.4^2 - 0.375^2) ahead of that line, 0.375 m below the hip.
    const auto forward = at::tensor({-std::sin(yaw), std::cos(yaw), 0.0}, at::kDouble);
    for (int knee : {4, 5}) {
      EXPECT_NEAR(moved[1][knee].dot(forward).item<double>(), std::sqrt(0.16 - 0.375 * 0.375), 1e-6);
      EXPECT_NEAR(moved[1][knee][2].item<double>(), -0.025, 1e-6);
    }
    // The sparse input is the crouched body's.
    EXPECT_TRUE(at::allclose(low.sparse.narrow(1, 36, 3).to(at::kDouble),
                             low.joints_world.select(1, 15).to(at::kDouble), 1e-5, 1e-6));
  }
}

TEST(Crouch, AnOverstretchedKneeStillFoldsForward) {
  // The left knee 2 degrees behind the hip-ankle line (thigh back, shank forward, foot level).
  auto seq = standing(2, 0.0);
  auto local = geo::sixd_to_matrix(seq.rotation_local.to(at::kDouble).reshape({2, 22, 6}));
  local.select(1, 1).copy_(elementary('X', -2).expand({2, 3, 3}));
  local.select(1, 4).copy_(elementary('X', 4).expand({2, 3, 3}));
  local.select(1, 7).copy_(elementary('X', -2).expand({2, 3, 3}));
  seq = data::build_sequence(local, seq.trans.to(at::kDouble), seq.skeleton, 60.0, false);
  auto knee_ahead_of_hip = [](const data::PreparedSequence& s) {  // forward is +y
    return (s.joints_world[0][4][1] - s.joints_world[0][1][1]).item<double>();
  };
  ASSERT_LT(knee_ahead_of_hip(seq), -0.01);
  auto low = data::crouch(seq, 0.05);
  EXPECT_GT(knee_ahead_of_hip(low), 0.1);
  EXPECT_LT((low.joints_world[0][7] - seq.joints_world[0][7]).abs().max().item<double>(), 1e-6);
}

TEST(Crouch, NoCrouchChangesNothingAndBadOnesAreRefused) {
  auto seq = standing(3, 0.3);
  auto same = data::crouch(seq, 0.0);
  EXPECT_TRUE(at::allclose(same.rotation_local, seq.rotation_local, 1e-6, 1e-6));
  EXPECT_TRUE(at::allclose(same.sparse, seq.sparse, 1e-6, 1e-6));
  for (double bad : {-0.01, 0.6, std::nan("")}) {
    try {
      data::crouch(seq, bad);
      FAIL() << "a crouch of " << bad << " m was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("crouch: expected a crouch of 0 to 0.5 m"), std::string::npos)
          << e.what();
    }
  }
}

}  // namespace
