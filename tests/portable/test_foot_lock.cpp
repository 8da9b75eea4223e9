// The foot lock (engine/foot_lock.h): a planted foot does not move, a lifted one is free, the
// release is gradual, no foot goes under the floor, the body stays on its head, and nothing
// turns NaN when a leg cannot reach.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "engine/foot_lock.h"
#include "portable_fixtures.h"
#include "sage/sage.h"
#include "sage/tracker.h"
#include "standing_poses.h"

namespace en = sage::engine;

namespace {

constexpr int kLeftAnkle = 7, kRightAnkle = 8, kLeftToes = 10, kRightToes = 11, kHead = 15;

// A body standing upright in its rest pose (z up, facing +y, left at +x): ankles 11 cm and
// toes 4 cm above the floor (FootLockOptions' flat foot) when the pelvis is at 0.95 m.
en::Body standing_body() {
  en::Body body;
  auto& o = body.offsets;
  o[0] = {0, 0, 0.95};
  o[1] = {0.09, 0, -0.06};
  o[2] = {-0.09, 0, -0.06};
  o[4] = o[5] = {0, 0, -0.39};
  o[7] = o[8] = {0, 0, -0.39};
  o[10] = o[11] = {0, 0.12, -0.07};
  o[3] = {0, 0, 0.1};
  o[6] = o[9] = {0, 0, 0.12};
  o[12] = {0, 0, 0.15};
  o[15] = {0, 0, 0.12};
  o[13] = {0.04, 0, 0.1};
  o[14] = {-0.04, 0, 0.1};
  o[16] = {0.12, 0, 0};
  o[17] = {-0.12, 0, 0};
  o[18] = {0.26, 0, 0};
  o[19] = {-0.26, 0, 0};
  o[20] = {0.24, 0, 0};
  o[21] = {-0.24, 0, 0};
  return body;
}

using Frame = std::array<en::Mat3, 22>;

en::Mat3 identity() { return en::axis_angle({1, 0, 0}, 0); }

Frame rest_frame() {
  Frame f;
  f.fill(identity());
  return f;
}

// The head where the rest pose puts it, moved by `shift`.
en::Vec3 head_at(const en::Body& body, const Frame& local, const en::Vec3& shift) {
  en::Posed posed;
  en::forward(body, local.data(), posed);
  return en::add(posed.position[kHead], shift);
}

struct Result {
  Frame local;
  en::Posed posed;
};

// One frame through place_by_head, then the lock.
Result lock_frame(en::FootLock& lock, const en::Body& body, Frame local, const en::Vec3& head) {
  Result r;
  en::place_by_head(body, local.data(), head, r.posed);
  lock.apply(local.data(), r.posed);
  r.local = local;
  return r;
}

double distance(const en::Vec3& a, const en::Vec3& b) { return en::norm(en::sub(a, b)); }

}  // namespace

TEST(FootLock, AStandingFootDoesNotMoveWhileThePredictionJitters) {
  const en::Body body = standing_body();
  en::FootLock lock(body);
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0, 1);
  const en::Vec3 head = head_at(body, rest_frame(), {0, 0, 0});
  std::vector<Result> results;
  for (int t = 0; t < 90; ++t) {
    // Knees a little bent; the network's legs tremble (a tenth of a degree a frame) and the
    // trunk sways with the head.
    Frame local = rest_frame();
    local[4] = local[5] = en::axis_angle({1, 0, 0}, -0.25);
    for (int j : {1, 2, 4, 5, 7, 8}) {
      const en::Vec3 axis{noise(rng), noise(rng), noise(rng)};
      local[size_t(j)] =
          en::mul(en::axis_angle(en::scale(axis, 1 / en::norm(axis)), 0.0015 * std::fabs(noise(rng))),
                  local[size_t(j)]);
    }
    const en::Vec3 sway{0.002 * noise(rng), 0.002 * noise(rng), 0.001 * noise(rng)};
    results.push_back(lock_frame(lock, body, local, en::add(head, sway)));
    ASSERT_TRUE(lock.planted(0) && lock.planted(1)) << "frame " << t;
  }
  for (size_t t = 1; t < results.size(); ++t)
    for (int joint : {kLeftAnkle, kRightAnkle, kLeftToes, kRightToes})
      EXPECT_LT(distance(results[t].posed.position[size_t(joint)], results[0].posed.position[size_t(joint)]),
                1e-9)
          << "frame " << t << ", joint " << joint;
}

TEST(FootLock, ALiftedFootIsFreeAndTheBodyStaysOnTheHead) {
  const en::Body body = standing_body();
  en::FootLock lock(body);
  const en::Vec3 head = head_at(body, rest_frame(), {0, 0, 0});
  for (int t = 0; t < 30; ++t) {
    // The left leg swings forward and up (hip and knee flexed), well off the floor.
    Frame local = rest_frame();
    local[1] = en::axis_angle({1, 0, 0}, 0.6 + 0.02 * t);
    local[4] = en::axis_angle({1, 0, 0}, -0.9);
    en::Posed free;
    en::place_by_head(body, local.data(), head, free);
    const Result r = lock_frame(lock, body, local, head);
    EXPECT_FALSE(lock.planted(0));
    for (int j : {1, 4, 7, 10}) {
      EXPECT_EQ(r.local[size_t(j)], local[size_t(j)]) << "frame " << t << ", joint " << j;
      EXPECT_EQ(r.posed.position[size_t(j)], free.position[size_t(j)]) << "frame " << t << ", joint " << j;
    }
    // Hips, knees and ankles only: the pelvis, trunk, arms and head are where they were.
    for (int j : {0, 3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21})
      EXPECT_EQ(r.posed.position[size_t(j)], free.position[size_t(j)]) << "frame " << t << ", joint " << j;
    EXPECT_LT(distance(r.posed.position[kHead], head), 1e-12);
  }
}

TEST(FootLock, AFootThatLiftsEasesToThePredictionAndAFootThatLandsPlants) {
  const en::Body body = standing_body();
  en::FootLockOptions options;
  en::FootLock lock(body, options);
  const en::Vec3 head = head_at(body, rest_frame(), {0, 0, 0});
  // Standing, then the prediction's right foot slides out fast (1.5 m/s) for 6 frames, then
  // stands again 15 cm out.
  en::Vec3 previous{};
  bool released = false;
  for (int t = 0; t < 60; ++t) {
    const double slide = std::clamp(t - 10, 0, 6) * 0.025;
    Frame local = rest_frame();
    // Turning the right hip about y moves the right foot out sideways (and 1.5 cm up).
    local[2] = en::axis_angle({0, 1, 0}, std::asin(slide / 0.78));
    en::Posed free;
    en::place_by_head(body, local.data(), head, free);
    const Result r = lock_frame(lock, body, local, head);
    const en::Vec3 ankle = r.posed.position[kRightAnkle];
    ASSERT_TRUE(std::isfinite(ankle[0]) && std::isfinite(ankle[1]) && std::isfinite(ankle[2]));
    if (t > 0) {
      EXPECT_LT(distance(ankle, previous), 0.05) << "frame " << t << ": the foot jumps";
    }
    previous = ankle;
    if (t < 10) {
      EXPECT_TRUE(lock.planted(1));
    }
    if (t >= 11 && t <= 16) {
      EXPECT_FALSE(lock.planted(1)) << "frame " << t;
      released = true;
    }
    // Well after the release and the landing, the foot stands where the prediction put it down.
    if (t > 40) {
      EXPECT_TRUE(lock.planted(1)) << "frame " << t;
      EXPECT_LT(distance(ankle, free.position[kRightAnkle]), 0.02) << "frame " << t;
    }
  }
  EXPECT_TRUE(released);
}

TEST(FootLock, AFootSlidingWithAWalkingBodyIsHeldAndOneFasterThanTheBodyIsFree) {
  // The body walks forward (+y) at 1.5 m/s, knees a little bent. The prediction's left foot
  // slides along with the body (1.5 m/s, faster than plant_speed and lift_speed): a stance foot
  // the network lets slide. Its right foot swings forward 3 m/s faster than the body. Without
  // the body's shares the sliding foot lifts (1.5 m/s is over lift_speed) and follows it.
  const en::Body body = standing_body();
  constexpr double kBodySpeed = 1.5, kFps = 60;
  for (const double share : {0.0, 1.5}) {
    en::FootLockOptions options;
    options.plant_body_share = share;
    options.lift_body_share = share > 0 ? 2.0 : 0.0;
    en::FootLock lock(body, options);
    std::vector<Result> results;
    for (int t = 0; t < 4; ++t) {
      Frame local = rest_frame();
      local[4] = local[5] = en::axis_angle({1, 0, 0}, -0.25);
      local[2] = en::axis_angle({1, 0, 0}, std::asin(3.0 / kFps * t / 0.78));  // the right hip swings
      const en::Vec3 head = head_at(body, rest_frame(), {0, kBodySpeed / kFps * t, 0});
      results.push_back(lock_frame(lock, body, local, head));
      if (t == 0) continue;
      EXPECT_EQ(lock.planted(0), share > 0) << "share " << share << ", frame " << t;
      EXPECT_FALSE(lock.planted(1)) << "share " << share << ", frame " << t;
      if (share > 0) {
        for (int joint : {kLeftAnkle, kLeftToes})
          EXPECT_LT(distance(results[size_t(t)].posed.position[size_t(joint)],
                             results[0].posed.position[size_t(joint)]),
                    1e-9)
              << "frame " << t << ", joint " << joint;
      } else if (t >= 2) {  // easing from where it stood, past the first frame of the release
        EXPECT_GT(results[size_t(t)].posed.position[kLeftAnkle][1],
                  results[0].posed.position[kLeftAnkle][1] + 0.01)
            << "frame " << t;
      }
    }
  }
}

TEST(FootLock, NoFootGoesUnderTheFloor) {
  const en::Body body = standing_body();
  en::FootLock lock(body);
  // The head 6 cm lower than the body stands: the soles as predicted are 6 cm under the floor.
  const en::Vec3 head = head_at(body, rest_frame(), {0, 0, -0.06});
  for (int t = 0; t < 20; ++t) {
    const Result r = lock_frame(lock, body, rest_frame(), head);
    for (int joint : {kLeftAnkle, kRightAnkle})
      EXPECT_GE(r.posed.position[size_t(joint)][2], 0.11 - 1e-9) << "frame " << t << ", joint " << joint;
    for (int joint : {kLeftToes, kRightToes})  // on the floor, not above it
      EXPECT_NEAR(r.posed.position[size_t(joint)][2], 0.04, 1e-9) << "frame " << t << ", joint " << joint;
    EXPECT_GT(r.posed.position[4][1], r.posed.position[1][1]);  // the knees bend forward
    EXPECT_LT(distance(r.posed.position[kHead], head), 1e-12);
  }
}

TEST(FootLock, ALegThatCannotReachStaysFiniteAndStraight) {
  const en::Body body = standing_body();
  en::FootLock lock(body);
  const en::Vec3 head = head_at(body, rest_frame(), {0, 0, 0});
  lock_frame(lock, body, rest_frame(), head);  // both feet plant
  // The head rises 3 cm a frame (a jump): the planted feet are soon out of reach, then lift.
  for (int t = 1; t < 20; ++t) {
    const Result r = lock_frame(lock, body, rest_frame(), en::add(head, {0, 0, 0.03 * t}));
    for (const auto& m : r.local)
      for (double v : m) ASSERT_TRUE(std::isfinite(v)) << "frame " << t;
    const double leg = distance(r.posed.position[1], r.posed.position[kLeftAnkle]);
    EXPECT_LE(leg, 0.78 + 1e-9) << "frame " << t;
    EXPECT_GT(leg, 0.76) << "frame " << t;
  }
}

TEST(FootLock, ResetForgetsWhereAFootWasPlanted) {
  const en::Body body = standing_body();
  en::FootLock lock(body);
  const en::Vec3 head = head_at(body, rest_frame(), {0, 0, 0});
  lock_frame(lock, body, rest_frame(), head);
  lock.reset();
  EXPECT_FALSE(lock.planted(0));
  // After a reset, a body 10 cm to the side plants where it is now, not where it was.
  const en::Vec3 moved = en::add(head, {0.1, 0, 0});
  const Result r = lock_frame(lock, body, rest_frame(), moved);
  en::Posed free;
  const Frame rest = rest_frame();
  en::place_by_head(body, rest.data(), moved, free);
  EXPECT_LT(distance(r.posed.position[kLeftAnkle], free.position[kLeftAnkle]), 1e-12);
}

TEST(FootLock, BadOptionsAreRefused) {
  en::FootLockOptions o;
  o.lift_height = o.plant_height / 2;
  EXPECT_THROW(en::FootLock(standing_body(), o), std::exception);
  o = {};
  o.fps = std::nan("");
  EXPECT_THROW(en::validate(o, "test"), std::exception);
  o = {};
  o.release_frames = -1;
  EXPECT_THROW(en::validate(o, "test"), std::exception);
  o = {};
  o.lift_body_share = o.plant_body_share / 2;
  EXPECT_THROW(en::validate(o, "test"), std::exception);
  EXPECT_NO_THROW(en::validate(en::FootLockOptions{}, "test"));
}

// On the shipped model: a user standing still with the hands swinging. With the lock (the
// default) the feet the network puts down stand still to the micrometre; without it they are
// the network's, which moves them. The C API's switch is the same switch.
TEST(FootLock, TheTrackerHoldsAStandingUsersFeetAndTheCApiTurnsItOff) {
  // The user as tall as the model's body: the head as high as puts the lower toes where they
  // stand when the foot is flat (FootLockOptions::toe_height).
  float drop = 0;
  auto run = [&drop](bool foot_lock) {
    sage::TrackerOptions options;
    options.foot_lock = foot_lock;
    sage::Tracker tracker(sage::test::kShippedModel, options);
    std::vector<sage::BodyPose> bodies;
    for (int i = 0; i < 60; ++i) {
      auto p = sage::test::standing_poses(i);
      for (auto& pose : p) pose.position[2] -= drop;
      tracker.push(i / 60.0, p[0], p[1], p[2]);
      sage::BodyPose body;
      if (tracker.latest(body)) bodies.push_back(body);
    }
    return bodies;
  };
  auto largest_motion = [](const std::vector<sage::BodyPose>& bodies, int joint) {
    double largest = 0;
    for (size_t i = 30; i < bodies.size(); ++i)
      for (int k = 0; k < 3; ++k)
        largest = std::max(largest, double(std::fabs(bodies[i].joint_positions[size_t(joint)][size_t(k)] -
                                                     bodies[30].joint_positions[size_t(joint)][size_t(k)])));
    return largest;
  };
  for (int pass = 0; pass < 3; ++pass) {  // the network's legs depend on the head's height
    const sage::BodyPose last = run(false).back();
    drop += std::min(last.joint_positions[kLeftToes][2], last.joint_positions[kRightToes][2]) -
            float(en::FootLockOptions{}.toe_height);
  }
  const auto locked = run(true), free = run(false);
  ASSERT_EQ(locked.size(), 60u);
  // A foot the network keeps on the floor (toes below the planting height throughout) stands
  // still; one it lifts clear is the network's.
  const en::FootLockOptions defaults;
  int on_floor = 0;
  double free_motion = 0;
  for (int foot = 0; foot < 2; ++foot) {
    double low = 1e9, high = -1e9;
    for (size_t i = 30; i < free.size(); ++i) {
      low = std::min(low, double(free[i].joint_positions[size_t(kLeftToes + foot)][2]));
      high = std::max(high, double(free[i].joint_positions[size_t(kLeftToes + foot)][2]));
    }
    for (int joint : {kLeftAnkle + foot, kLeftToes + foot}) {
      if (high < defaults.toe_height + defaults.plant_height) {
        EXPECT_LT(largest_motion(locked, joint), 1e-6) << "joint " << joint;
        free_motion = std::max(free_motion, largest_motion(free, joint));
      } else if (low > defaults.toe_height + defaults.lift_height) {
        for (size_t i = 30; i < free.size(); ++i)
          for (int k = 0; k < 3; ++k)
            EXPECT_NEAR(locked[i].joint_positions[size_t(joint)][size_t(k)],
                        free[i].joint_positions[size_t(joint)][size_t(k)], 1e-6)
                << "frame " << i << ", joint " << joint;
      }
    }
    on_floor += high < defaults.toe_height + defaults.plant_height;
  }
  ASSERT_GE(on_floor, 1) << "no foot on the floor: nothing to test";
  EXPECT_GT(free_motion, 1e-4);  // the network's feet do move: the lock had work to do

  sage_options options;
  sage_options_default(&options);
  EXPECT_EQ(options.use_foot_lock, 1);
  options.use_foot_lock = 0;
  sage_tracker* tracker = nullptr;
  ASSERT_EQ(sage_tracker_create(sage::test::kShippedModel.c_str(), &options, &tracker), SAGE_OK);
  for (int i = 0; i < 60; ++i) {
    auto standing = sage::test::standing_poses(i);
    for (auto& pose : standing) pose.position[2] -= drop;
    const auto p = sage::test::c_poses(standing);
    sage_tracker_push(tracker, i / 60.0, &p[0], &p[1], &p[2]);
  }
  sage_body body;
  ASSERT_EQ(sage_tracker_get_body(tracker, &body), SAGE_OK);
  for (int j = 0; j < 22; ++j)
    for (int k = 0; k < 3; ++k)
      EXPECT_EQ(body.joint_positions[j][k], free.back().joint_positions[size_t(j)][size_t(k)]);
  sage_tracker_destroy(tracker);
}
