// The T-pose every written skeleton is given (engine/t_pose.h): upright, arms horizontal, feet
// forward, bone lengths kept, and the same world motion.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "portable_fixtures.h"
#include "engine/t_pose.h"
#include "lying_body.h"
#include "sage/tracker.h"

namespace en = sage::engine;

namespace {

using sage::test::kShippedModel;

using sage::test::lying_ik_body;

using sage::test::rest_positions;

std::array<en::Mat3, 22> random_rotations(std::mt19937& rng) {
  std::normal_distribution<double> normal;
  std::array<en::Mat3, 22> r;
  for (auto& m : r) m = en::quaternion_to_matrix({normal(rng), normal(rng), normal(rng), normal(rng)});
  return r;
}

double max_difference(const en::Mat3& a, const en::Mat3& b) {
  double d = 0;
  for (size_t i = 0; i < 9; ++i) d = std::max(d, std::fabs(a[i] - b[i]));
  return d;
}

void expect_t_pose(const std::array<en::Vec3, 22>& p, double tolerance) {
  auto expect_along = [&](int from, int to, int axis, double sign) {
    const en::Vec3 d = en::sub(p[size_t(to)], p[size_t(from)]);
    for (int k = 0; k < 3; ++k) {
      if (k == axis) continue;
      EXPECT_NEAR(d[size_t(k)], 0, tolerance) << from << "->" << to << " axis " << k;
    }
    EXPECT_GT(sign * d[size_t(axis)], 0) << from << "->" << to;
  };
  constexpr int x = 0, y = 1, z = 2;
  for (int side = 0; side < 2; ++side) {
    const double left = side == 0 ? 1 : -1;
    const int hip = 1 + side, knee = 4 + side, ankle = 7 + side, foot = 10 + side;
    const int collar = 13 + side, shoulder = 16 + side, elbow = 18 + side, wrist = 20 + side;
    expect_along(hip, knee, y, -1);  // legs straight down
    expect_along(knee, ankle, y, -1);
    expect_along(ankle, foot, z, +1);         // feet forward
    expect_along(collar, shoulder, x, left);  // arms out to the side, horizontal
    expect_along(shoulder, elbow, x, left);
    expect_along(elbow, wrist, x, left);
    EXPECT_GT(left * (p[size_t(hip)][0] - p[0][0]), 0);  // the left hip on the left (+x)
  }
  EXPECT_NEAR(p[1][1], p[2][1], tolerance);  // hips level
  EXPECT_NEAR(p[1][2], p[2][2], tolerance);
  expect_along(0, 3, y, +1);  // spine up
  expect_along(9, 12, y, +1);
  expect_along(12, 15, y, +1);
  EXPECT_NEAR(p[13][1], p[14][1], tolerance);  // collars level
  EXPECT_NEAR(p[13][2], p[14][2], tolerance);
}

}  // namespace

TEST(TPose, TurnsALyingBodyUprightWithItsBoneLengths) {
  const en::Body body = lying_ik_body();
  const en::TPose pose = en::t_pose(body);
  expect_t_pose(rest_positions(pose.body), 1e-9);
  // spine2 sits on spine1 (a zero-length bone): folded, it takes half of spine3's bone.
  for (size_t j = 0; j < 22; ++j) EXPECT_EQ(pose.folded[j], j == 6) << j;
  const double spine3 = en::norm(body.offsets[9]);
  for (size_t j = 1; j < 22; ++j) {
    const double want = j == 6 || j == 9 ? spine3 / 2 : en::norm(body.offsets[j]);
    EXPECT_NEAR(en::norm(pose.body.offsets[j]), want, 1e-12) << j;
    EXPECT_GT(en::norm(pose.body.offsets[j]), 0.04) << "no zero-length bone: " << j;
  }
  EXPECT_EQ(pose.body.offsets[0], body.offsets[0]);  // the root's rest position stays
  for (const en::Mat3& c : pose.frames) {            // proper rotations
    const en::Mat3 ctc = en::transpose_mul(c, c);
    EXPECT_LT(max_difference(ctc, en::kIdentity), 1e-12);
  }
}

TEST(TPose, KeepsEveryJointWhereItWasForAnyPose) {
  const en::Body body = lying_ik_body();
  const en::TPose pose = en::t_pose(body);
  std::mt19937 rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    const auto local = random_rotations(rng);
    std::array<en::Mat3, 22> t_local, back;
    en::to_t_pose(pose, local.data(), t_local.data());
    en::from_t_pose(pose, t_local.data(), back.data());
    en::Posed a, b;
    en::forward(body, local.data(), a);
    en::forward(pose.body, t_local.data(), b);
    // The folded spine2 lies midway between spine1 and spine3; every other joint stays.
    const en::Vec3 middle = en::scale(en::add(a.position[3], a.position[9]), 0.5);
    EXPECT_LT(en::norm(en::sub(b.position[6], middle)), 1e-12);
    en::Posed placed = a;
    en::place_folded_joints(pose, placed.position.data());
    for (size_t j = 0; j < 22; ++j) {
      if (j != 6) {
        EXPECT_LT(en::norm(en::sub(a.position[j], b.position[j])), 1e-12) << j;
      }
      EXPECT_LT(en::norm(en::sub(placed.position[j], b.position[j])), 1e-12) << j;
      // global rotations become G_j C_j^T (spine1 takes spine2's, folded into it)
      const size_t g = j == 3 ? 6 : j;
      EXPECT_LT(max_difference(b.global[j], en::mul(a.global[g], en::transpose(pose.frames[g]))), 1e-12) << j;
    }
    // Back in the model's rest, spine1 carries both rotations and spine2 none.
    EXPECT_LT(max_difference(back[3], en::mul(local[3], local[6])), 1e-12);
    EXPECT_LT(max_difference(back[6], en::kIdentity), 1e-12);
    EXPECT_LT(max_difference(t_local[6], en::kIdentity), 1e-12);
    for (size_t j = 0; j < 22; ++j) {
      if (j != 3 && j != 6) {
        EXPECT_LT(max_difference(back[j], local[j]), 1e-12) << j;
      }
    }
  }
}

TEST(TPose, ABodyInTheTPoseStaysAsItIs) {
  const en::TPose first = en::t_pose(lying_ik_body());
  const en::TPose again = en::t_pose(first.body);
  for (size_t j = 0; j < 22; ++j) {
    EXPECT_FALSE(again.folded[j]) << j;
    EXPECT_LT(max_difference(again.frames[j], en::kIdentity), 1e-12) << j;
    EXPECT_LT(en::norm(en::sub(again.body.offsets[j], first.body.offsets[j])), 1e-12) << j;
  }
  // The model's body comes back from the T-pose, its frames and its folds.
  const en::Body back = en::body_from_t_pose(first);
  for (size_t j = 0; j < 22; ++j)
    EXPECT_LT(en::norm(en::sub(back.offsets[j], sage::test::kLyingBodyOffsets[j])), 1e-12) << j;
}

TEST(TPose, EndSitesContinueTheBone) {
  const en::Vec3 end = en::end_site_offset({0.223, 0, 0});
  EXPECT_NEAR(end[0], 0.1115, 1e-12);
  EXPECT_EQ(end[1], 0);
  const en::Vec3 head = en::end_site_offset({0, 0.02, 0});
  EXPECT_NEAR(head[1], 0.05, 1e-12);  // at least 5 cm
  EXPECT_EQ(en::end_site_offset({0, 0, 0}), (en::Vec3{0, 0, 0}));
}

// The tracker's skeleton is the T-pose in the caller's convention (Unity: y up, x right, facing
// +z), and its local rotations rebuild its world joints by forward kinematics.
TEST(TPose, TrackerSkeletonIsATPoseItsBodiesAreRelativeTo) {
  sage::TrackerOptions options;
  options.frame = sage::WorldConvention::Unity;
  sage::Tracker tracker(kShippedModel, options);
  const auto offsets = tracker.skeleton_offsets();
  const auto parents = tracker.skeleton_parents();
  std::array<en::Vec3, 22> rest;
  for (size_t j = 0; j < 22; ++j) {
    const en::Vec3 o{offsets[j][0], offsets[j][1], offsets[j][2]};
    rest[j] = parents[j] < 0 ? o : en::add(rest[size_t(parents[j])], o);
  }
  // Unity's x is right: mirror it to SMPL's left-is-+x before the T-pose checks.
  // A real body is not exactly symmetric: its hips and spine are level and upright to 0.1 mm.
  for (auto& p : rest) p[0] = -p[0];
  expect_t_pose(rest, 1e-4);

  sage::BodyPose body;
  for (int i = 0; i < 6; ++i) {  // a few frames: qemu runs this too
    const double t = i / 60.0;
    sage::TrackedPose head, left, right;
    head.position = {0, 1.62f, 0};
    left.position = {-0.2f, 1.3f, float(0.25 + 0.05 * std::sin(4 * t))};
    right.position = {0.2f, 1.3f, 0.25f};
    tracker.push(t, head, left, right);
  }
  ASSERT_TRUE(tracker.latest(body));
  // FK with the matrices in Unity's own axes (a change of basis keeps products as they are).
  auto matrix = [](const std::array<float, 4>& q) {
    return en::quaternion_to_matrix({q[3], q[0], q[1], q[2]});
  };
  std::array<en::Mat3, 22> global;
  std::array<en::Vec3, 22> position;
  for (size_t j = 0; j < 22; ++j) {
    const en::Vec3 o{offsets[j][0], offsets[j][1], offsets[j][2]};
    if (parents[j] < 0) {
      global[j] = matrix(body.root_rotation);
      position[j] = {body.root_position[0], body.root_position[1], body.root_position[2]};
    } else {
      const size_t p = size_t(parents[j]);
      global[j] = en::mul(global[p], matrix(body.local_rotations[j]));
      position[j] = en::add(position[p], en::rotate(global[p], o));
    }
    const en::Vec3 want{body.joint_positions[j][0], body.joint_positions[j][1], body.joint_positions[j][2]};
    EXPECT_LT(en::norm(en::sub(position[j], want)), 1e-4) << sage::Tracker::joint_names()[j];
  }
}
