// The tracked-point lock: reachable targets met exactly, unreachable ones reached for with a
// straight arm, the network's elbow side kept, continuity across the reach, no NaN ever.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <cstring>
#include <tuple>

#include "../eval/eval_fixtures.h"
#include "geometry/fk.h"
#include "geometry/ik.h"
#include "geometry/rotation.h"
#include "sage/error.h"

using namespace sage::geo;

namespace {

constexpr int kLeftShoulder = 16, kRightShoulder = 17, kLeftElbow = 18, kRightElbow = 19;
constexpr double kDeg = 180.0 / 3.14159265358979323846;

struct Placed {
  at::Tensor global, position;  // (T,22,3,3), (T,22,3)
};

// FK with the root at rest, translated so the head lies on `head` (T,3).
Placed place(const Skeleton& skeleton, const at::Tensor& local, const at::Tensor& head) {
  auto fk = forward_kinematics(skeleton, local);
  auto shift = head - fk.positions.select(1, smpl::kHead);
  return {fk.global_rotations, fk.positions + shift.unsqueeze(1)};
}

// Angle in degrees between rotation matrices (...,3,3).
at::Tensor angle_between(const at::Tensor& a, const at::Tensor& b) {
  auto rel = at::matmul(a.transpose(-1, -2), b);
  auto c = ((rel.diagonal(0, -2, -1).sum(-1) - 1) / 2).clamp(-1, 1);
  return at::acos(c) * kDeg;
}

at::Tensor angle_between_vectors(const at::Tensor& a, const at::Tensor& b) {
  auto c = (a * b).sum(-1) / (a.norm(2, -1) * b.norm(2, -1));
  return at::acos(c.clamp(-1, 1)) * kDeg;
}

struct Scene {
  Skeleton skeleton = sage::test::smpl_like_skeleton();
  at::Tensor predicted;                           // (T,22,3,3) the "network's" pose
  at::Tensor truth;                               // (T,22,3,3) the pose the targets come from
  at::Tensor target_rotations, target_positions;  // (T,3,3,3), (T,3,3)
};

// Targets from a ground-truth motion; the prediction is that motion perturbed (a network that
// is close but not exact), both on the same body.
Scene make_scene(int64_t frames, double error_amplitude) {
  Scene s;
  auto truth_aa = sage::test::smooth_axis_angles(frames, 0.4, 1);
  auto error_aa = sage::test::smooth_axis_angles(frames, error_amplitude, 2);
  s.truth = axis_angle_to_matrix(truth_aa);
  s.predicted = at::matmul(s.truth, axis_angle_to_matrix(error_aa));
  auto fk = forward_kinematics(s.skeleton, s.truth);
  std::vector<int64_t> observed = {smpl::kHead, smpl::kLeftWrist, smpl::kRightWrist};
  auto index = at::tensor(observed, at::kLong);
  // A walking user: the whole body drifts in the world.
  auto drift = at::zeros({frames, 1, 3}, at::kDouble);
  drift.select(2, 0) = at::arange(frames, at::kDouble).view({frames, 1}) * 0.01;
  s.target_rotations = fk.global_rotations.index_select(1, index);
  s.target_positions = fk.positions.index_select(1, index) + drift;
  return s;
}

// Frames where the target of arm k (1 left, 2 right) lies inside the soft reach of the shoulder
// of `body`: measured on the locked body, the arm must meet the target exactly there; on the
// predicted one (with no neck share), the collar must stay as predicted.
at::Tensor within_reach(const Scene& s, const Placed& body, int k) {
  const int shoulder = k == 1 ? kLeftShoulder : kRightShoulder;
  const int elbow = k == 1 ? kLeftElbow : kRightElbow;
  const int wrist = k == 1 ? smpl::kLeftWrist : smpl::kRightWrist;
  const double reach = (s.skeleton.offsets[elbow].norm() + s.skeleton.offsets[wrist].norm()).item<double>();
  auto distance = (s.target_positions.select(1, k) - body.position.select(1, shoulder)).norm(2, -1);
  return distance < (1 - IkOptions().reach_softness) * reach;
}

TEST(TrackedPointLock, ReachableTargetsAreMetExactly) {
  Scene s = make_scene(120, 0.15);
  auto locked = lock_to_tracked_points(s.skeleton, s.predicted, s.target_rotations, s.target_positions);
  auto before = place(s.skeleton, s.predicted, s.target_positions.select(1, 0));
  auto p = place(s.skeleton, locked, s.target_positions.select(1, 0));
  for (int k = 0; k < 3; ++k) {
    const int joint = k == 0 ? smpl::kHead : k == 1 ? smpl::kLeftWrist : smpl::kRightWrist;
    auto frames = k == 0 ? at::ones({120}, at::kBool) : within_reach(s, p, k);
    ASSERT_GT(frames.sum().item<int64_t>(), 20) << "targets reachable, joint " << joint;
    auto position_error = (p.position.select(1, joint) - s.target_positions.select(1, k)).norm(2, -1);
    auto rotation_error = angle_between(p.global.select(1, joint), s.target_rotations.select(1, k));
    EXPECT_LT(position_error.masked_select(frames).max().item<double>(), 1e-3) << joint;  // < 1 mm
    EXPECT_LT(rotation_error.max().item<double>(), 0.1) << "joint " << joint;             // < 0.1 deg
    // Beyond the reach the wrist still gets closer than the network put it.
    auto error_before = (before.position.select(1, joint) - s.target_positions.select(1, k)).norm(2, -1);
    EXPECT_TRUE((position_error <= error_before + 1e-9).all().item<bool>()) << joint;
  }
  // Before the lock the prediction was far off (the test measures something).
  EXPECT_GT((before.position.select(1, smpl::kLeftWrist) - s.target_positions.select(1, 1))
                .norm(2, -1)
                .mean()
                .item<double>(),
            0.05);
  // Only the head chain and the arms change: legs and spine keep the network's rotations.
  for (int j : {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11})
    EXPECT_TRUE(at::allclose(locked.select(1, j), s.predicted.select(1, j), 0, 1e-12)) << j;
}

TEST(TrackedPointLock, ElbowStaysOnTheNetworksSide) {
  Scene s = make_scene(120, 0.15);
  IkOptions head_alone;  // the neck keeps its rotation, so the body stays where it was placed
  head_alone.neck_share = 0;
  auto locked =
      lock_to_tracked_points(s.skeleton, s.predicted, s.target_rotations, s.target_positions, head_alone);
  auto before = place(s.skeleton, s.predicted, s.target_positions.select(1, 0));
  auto after = place(s.skeleton, locked, s.target_positions.select(1, 0));
  for (auto [shoulder, elbow, k] :
       {std::tuple{kLeftShoulder, kLeftElbow, 1}, std::tuple{kRightShoulder, kRightElbow, 2}}) {
    auto frames = within_reach(s, before, k);  // the collar stays, so the shoulder does too
    ASSERT_GT(frames.sum().item<int64_t>(), 20);
    auto S = after.position.select(1, shoulder);
    EXPECT_LT(
        (S - before.position.select(1, shoulder)).norm(2, -1).masked_select(frames).max().item<double>(),
        1e-9);
    auto u = s.target_positions.select(1, k) - S;
    u = u / u.norm(2, -1, true);
    auto side = [&](const at::Tensor& E) {
      auto v = E - S;
      return v - (v * u).sum(-1, true) * u;  // the elbow's offset from the shoulder-target line
    };
    auto predicted_side = side(before.position.select(1, elbow));
    auto locked_side = side(after.position.select(1, elbow));
    // Same side, same plane: the locked offset is parallel to the predicted one.
    auto agreement = (predicted_side * locked_side).sum(-1);
    EXPECT_TRUE((agreement > 0).all().item<bool>()) << "arm " << k;
    EXPECT_LT(angle_between_vectors(predicted_side, locked_side).masked_select(frames).max().item<double>(),
              0.01);
  }
}

// Roll of local rotations (T,3,3) about the unit `axis` (R = twist * swing), radians.
at::Tensor roll_about(const at::Tensor& R, const at::Tensor& axis) {
  auto q = matrix_to_quaternion(R);  // (T,4) w x y z
  auto along = (q.narrow(-1, 1, 3) * axis).sum(-1);
  return 2 * at::atan2(along, q.select(-1, 0));
}

TEST(TrackedPointLock, WristKeepsTheNetworksRollAboutTheForearm) {
  Scene s = make_scene(120, 0.15);
  auto locked = lock_to_tracked_points(s.skeleton, s.predicted, s.target_rotations, s.target_positions);
  for (int wrist : {smpl::kLeftWrist, smpl::kRightWrist}) {
    auto axis = s.skeleton.offsets[wrist].to(at::kDouble);
    axis = axis / axis.norm();
    auto difference =
        roll_about(locked.select(1, wrist), axis) - roll_about(s.predicted.select(1, wrist), axis);
    difference = at::remainder(difference + M_PI, 2 * M_PI) - M_PI;
    EXPECT_LT(difference.abs().max().item<double>(), 1e-6) << "wrist " << wrist;
  }
  // Without the transfer the tracked roll change lands in the wrist (the test can fail).
  IkOptions wrist_alone;
  wrist_alone.forearm_roll_share = 0;
  auto plain =
      lock_to_tracked_points(s.skeleton, s.predicted, s.target_rotations, s.target_positions, wrist_alone);
  auto axis = s.skeleton.offsets[smpl::kLeftWrist].to(at::kDouble);
  axis = axis / axis.norm();
  auto difference = roll_about(plain.select(1, smpl::kLeftWrist), axis) -
                    roll_about(s.predicted.select(1, smpl::kLeftWrist), axis);
  difference = at::remainder(difference + M_PI, 2 * M_PI) - M_PI;
  EXPECT_GT(difference.abs().max().item<double>(), 0.05);
}

// One frame of the rest pose.
std::array<Mat3, 22> identity_pose() {
  std::array<Mat3, 22> pose;
  pose.fill({1, 0, 0, 0, 1, 0, 0, 0, 1});
  return pose;
}

TrackedFrame rest_targets(const Skeleton& skeleton) {
  auto rest = skeleton.rest_positions();
  TrackedFrame f;
  for (auto [point, joint] :
       {std::pair{&f.head, smpl::kHead}, std::pair{&f.left_wrist, 20}, std::pair{&f.right_wrist, 21}}) {
    point->rotation = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    for (int k = 0; k < 3; ++k) point->position[k] = rest[joint][k].item<double>();
  }
  return f;
}

at::Tensor as_tensor(const std::array<Mat3, 22>& pose) {
  auto t = at::empty({1, 22, 3, 3}, at::kDouble);
  std::memcpy(t.data_ptr<double>(), pose.data(), sizeof(double) * 22 * 9);
  return t;
}

at::Tensor positions_of(const Skeleton& skeleton, const std::array<Mat3, 22>& pose,
                        const TrackedFrame& targets) {
  auto head =
      at::tensor({targets.head.position[0], targets.head.position[1], targets.head.position[2]}, at::kDouble)
          .view({1, 3});
  return place(skeleton, as_tensor(pose), head).position[0];
}

at::Tensor vec(const Vec3& v) { return at::tensor({v[0], v[1], v[2]}, at::kDouble); }

double left_arm_reach(const Skeleton& skeleton) {
  auto rest = skeleton.rest_positions();
  return (rest[18] - rest[16]).norm().item<double>() + (rest[20] - rest[18]).norm().item<double>();
}

// The rest pose with the left elbow bent by `radians` about z.
std::array<Mat3, 22> bent_left_elbow(double radians) {
  auto pose = identity_pose();
  auto bend = axis_angle_to_matrix(at::tensor({0.0, 0.0, radians}, at::kDouble)).contiguous();
  std::memcpy(pose[kLeftElbow].data(), bend.data_ptr<double>(), sizeof(Mat3));
  return pose;
}

TEST(TrackedPointLock, UnreachableTargetGivesAStraightArmPointingAtIt) {
  Skeleton skeleton = sage::test::smpl_like_skeleton();
  const Body body = body_of(skeleton);
  auto rest = skeleton.rest_positions();
  const double reach = left_arm_reach(skeleton);
  auto pose = bent_left_elbow(1.0);  // the lock has to straighten it
  TrackedFrame targets = rest_targets(skeleton);
  for (auto direction : {Vec3{1, 0.3, 0.4}, Vec3{0.2, -1, 0.5}, Vec3{0.1, 1, -0.2}}) {
    auto d = vec(direction);
    d = d / d.norm();
    auto goal = rest[16] + d * (2.0 * reach);
    for (int k = 0; k < 3; ++k) targets.left_wrist.position[k] = goal[k].item<double>();
    auto locked = pose;
    lock_frame(body, targets, locked.data());
    auto p = positions_of(skeleton, locked, targets);
    auto S = p[16], E = p[18], W = p[20];
    EXPECT_LT(angle_between_vectors(W - S, goal - S).item<double>(), 0.1);
    EXPECT_LT(angle_between_vectors(E - S, W - E).item<double>(), 1.0);  // straight
    EXPECT_GT((W - S).norm().item<double>(), 0.999 * reach);
    // The collar took a share: the shoulder moved towards the target, within its bound.
    EXPECT_LT((goal - S).norm().item<double>(), (goal - rest[16]).norm().item<double>());
  }
}

TEST(TrackedPointLock, NoSnapAcrossTheReach) {
  Skeleton skeleton = sage::test::smpl_like_skeleton();
  const Body body = body_of(skeleton);
  auto rest = skeleton.rest_positions();
  const double reach = left_arm_reach(skeleton);
  auto pose = bent_left_elbow(0.8);
  TrackedFrame targets = rest_targets(skeleton);
  auto d = vec({1, 0.2, 0.3});
  d = d / d.norm();
  at::Tensor previous;
  const int steps = 400;
  const double step = 0.6 * reach / steps;
  double largest_jump = 0;
  for (int i = 0; i <= steps; ++i) {
    auto goal = rest[16] + d * (0.7 * reach + i * step);
    for (int k = 0; k < 3; ++k) targets.left_wrist.position[k] = goal[k].item<double>();
    auto locked = pose;
    lock_frame(body, targets, locked.data());
    auto W = positions_of(skeleton, locked, targets)[20];
    if (previous.defined()) largest_jump = std::max(largest_jump, (W - previous).norm().item<double>());
    previous = W;
  }
  // The wrist never moves more than the target did (plus rounding): no snapping.
  EXPECT_LT(largest_jump, 1.01 * step);
}

TEST(TrackedPointLock, DegenerateInputGivesNoNaN) {
  Skeleton skeleton = sage::test::smpl_like_skeleton();
  const Body body = body_of(skeleton);
  auto rest = skeleton.rest_positions();
  auto check = [&](const std::array<Mat3, 22>& pose, const TrackedFrame& targets, const char* what) {
    auto locked = pose;
    lock_frame(body, targets, locked.data());
    for (const auto& m : locked)
      for (double v : m) ASSERT_TRUE(std::isfinite(v)) << what;
    // Still rotations.
    auto R = as_tensor(locked);
    auto should_be_identity = at::matmul(R.transpose(-1, -2), R);
    EXPECT_TRUE(at::allclose(should_be_identity, at::eye(3, at::kDouble).expand_as(R), 1e-9, 1e-9)) << what;
  };
  TrackedFrame targets = rest_targets(skeleton);
  // Target exactly at the shoulder.
  for (int k = 0; k < 3; ++k) targets.left_wrist.position[k] = rest[16][k].item<double>();
  check(identity_pose(), targets, "target at the shoulder");
  // Straight (collinear) bones with the target on their line, inside the reach.
  targets = rest_targets(skeleton);
  auto along = rest[16] + (rest[20] - rest[16]) * 0.5;
  for (int k = 0; k < 3; ++k) targets.left_wrist.position[k] = along[k].item<double>();
  check(identity_pose(), targets, "collinear bones, target on their line");
  // The same beyond the reach, and absurdly far.
  for (double far : {1.5, 1e6}) {
    auto beyond = rest[16] + (rest[20] - rest[16]) * far;
    for (int k = 0; k < 3; ++k) targets.left_wrist.position[k] = beyond[k].item<double>();
    check(identity_pose(), targets, "collinear bones, target beyond the reach");
  }
  // Head turned half a turn (the neck's share of a pi rotation).
  targets = rest_targets(skeleton);
  targets.head.rotation = {-1, 0, 0, 0, -1, 0, 0, 0, 1};
  check(identity_pose(), targets, "head turned by pi");
  // A body whose arm bones have zero length.
  Skeleton flat = skeleton;
  flat.offsets = skeleton.offsets.clone();
  flat.offsets[18].zero_();
  flat.offsets[20].zero_();
  auto locked = identity_pose();
  lock_frame(body_of(flat), rest_targets(skeleton), locked.data());
  for (const auto& m : locked)
    for (double v : m) EXPECT_TRUE(std::isfinite(v));
}

TEST(TrackedPointLock, RejectsOtherSkeletonsAndShapes) {
  Skeleton skeleton = sage::test::smpl_like_skeleton();
  Skeleton other = skeleton;
  other.parents[20] = 16;
  EXPECT_THROW(body_of(other), sage::Error);
  auto R = at::eye(3, at::kDouble).expand({4, 22, 3, 3});
  EXPECT_THROW(lock_to_tracked_points(skeleton, R, at::zeros({4, 3, 3, 3}, at::kDouble),
                                      at::zeros({3, 3, 3}, at::kDouble)),
               sage::Error);
}

}  // namespace
