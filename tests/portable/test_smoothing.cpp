// The output smoothing (engine/smoothing.h) and its place in the stream, the tracker and the C
// API, on every platform the engine builds for.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "portable_fixtures.h"
#include "engine/model.h"
#include "engine/smoothing.h"
#include "engine/stream.h"
#include "engine/weights.h"
#include "sage/sage.h"
#include "sage/tracker.h"
#include "standing_poses.h"

namespace en = sage::engine;

namespace {

using sage::test::kShippedModel;

// Two joints: joint 0 smoothed with weight w, joint 1 passed through.
std::vector<float> step_frames(int frames) {
  std::vector<float> motion(size_t(frames) * 12);
  for (int t = 0; t < frames; ++t)
    for (int k = 0; k < 12; ++k) motion[size_t(t) * 12 + k] = t == 0 ? 0.0f : 1.0f + float(k);
  return motion;
}

}  // namespace

TEST(Smoothing, FollowsAStepAsAFirstOrderLowPass) {
  std::vector<float> motion = step_frames(4);
  en::MotionSmoother smoother({0.5, 1.0});
  ASSERT_TRUE(smoother.active());
  smoother.smooth_sequence(motion.data(), 4);
  for (int t = 0; t < 4; ++t) {
    const double reached = 1.0 - std::pow(0.5, t);  // y_t = 0.5 x_t + 0.5 y_{t-1}
    for (int k = 0; k < 6; ++k) {
      EXPECT_NEAR(motion[size_t(t) * 12 + k], reached * (1 + k), 1e-6) << "frame " << t;
      EXPECT_EQ(motion[size_t(t) * 12 + 6 + k], t == 0 ? 0.0f : 7.0f + float(k)) << "frame " << t;
    }
  }
}

TEST(Smoothing, StreamingEqualsTheSequenceAndResetRestarts) {
  const std::vector<float> input = step_frames(6);
  std::vector<float> sequence = input;
  en::MotionSmoother whole({0.3, 0.8});
  whole.smooth_sequence(sequence.data(), 6);

  en::MotionSmoother stream({0.3, 0.8});
  for (int pass = 0; pass < 2; ++pass) {  // the second pass after reset() repeats the first
    std::vector<float> pushed = input;
    for (int t = 0; t < 6; ++t) stream.push(pushed.data() + t * 12);
    EXPECT_EQ(pushed, sequence) << "pass " << pass;
    stream.reset();
  }
  EXPECT_NE(sequence, input);
}

TEST(Smoothing, WeightsOfOneOrNoneChangeNothing) {
  for (const std::vector<double>& weights : {std::vector<double>{}, std::vector<double>{1.0, 1.0}}) {
    en::MotionSmoother smoother(weights);
    EXPECT_FALSE(smoother.active());
    std::vector<float> motion = step_frames(3);
    smoother.smooth_sequence(motion.data(), 3);
    EXPECT_EQ(motion, step_frames(3));
  }
}

// The stream smooths its output frame by frame, after the refiner: the same frames as the
// unsmoothed stream passed through the smoother; Options::smooth = false turns it off.
TEST(Smoothing, TheStreamSmoothsItsFramesWhereTheModelSaysSo) {
  en::ModelWeights file = en::read_model_weights(kShippedModel);
  sage::engine::ModelConfig config = file.config();
  config.smoothing.joint_weights.assign(size_t(config.joints), 1.0);
  for (int j : {0, 3, 6, 9}) config.smoothing.joint_weights[size_t(j)] = 0.5;
  en::Model model(config, file.weights, en::Backend::Generic);

  en::Stream::Options on, off;
  off.smooth = false;
  en::Stream smoothed(model, on), unsmoothed(model, off);
  en::MotionSmoother reference(config.smoothing.joint_weights);
  const int64_t width = config.sparse_dim(), dim = config.motion_dim();
  std::vector<float> frame(static_cast<size_t>(width)), a(static_cast<size_t>(dim)),
      b(static_cast<size_t>(dim));
  double largest_change = 0;
  for (int t = 0; t < 8; ++t) {
    for (int64_t i = 0; i < width; ++i) frame[size_t(i)] = 0.1f * std::sin(0.3f * float(t + i));
    smoothed.push(frame.data(), a.data());
    unsmoothed.push(frame.data(), b.data());
    std::vector<float> raw = b;
    reference.push(b.data());
    for (int64_t i = 0; i < dim; ++i) {
      ASSERT_NEAR(a[size_t(i)], b[size_t(i)], 1e-6) << "frame " << t << " value " << i;
      const bool passed_through = i / 6 != 0 && i / 6 != 3 && i / 6 != 6 && i / 6 != 9;
      if (passed_through) {
        ASSERT_EQ(a[size_t(i)], raw[size_t(i)]) << "frame " << t << " value " << i;
      }
      largest_change = std::max(largest_change, double(std::abs(a[size_t(i)] - raw[size_t(i)])));
    }
  }
  EXPECT_GT(largest_change, 1e-3);  // the smoothing did something
}

namespace {

// A person standing and swaying, the hands circling; AMASS frame (z up), 60 fps.
std::array<sage::TrackedPose, 3> swaying_poses(int frame) {
  const double t = frame / 60.0;
  std::array<sage::TrackedPose, 3> p;
  p[0].position = {float(0.03 * std::sin(3 * t)), 0.0f, 1.62f};
  p[1].position = {0.05f, 0.2f, float(1.3 + 0.05 * std::sin(5 * t))};
  p[2].position = {-0.05f, float(0.2 + 0.04 * std::sin(4 * t)), float(1.3 + 0.04 * std::cos(4 * t))};
  return p;
}

constexpr int kTrackerFrames = 24;

std::vector<sage::BodyPose> tracker_bodies(bool smoothing) {
  sage::TrackerOptions options;
  options.backend = "generic";
  options.ik = false;
  options.smoothing = smoothing;
  sage::Tracker tracker(kShippedModel, options);
  std::vector<sage::BodyPose> bodies;
  for (int i = 0; i < kTrackerFrames; ++i) {
    const auto p = swaying_poses(i);
    tracker.push(i / 60.0, p[0], p[1], p[2]);
    sage::BodyPose body;
    EXPECT_TRUE(tracker.latest(body));
    bodies.push_back(body);
  }
  return bodies;
}

}  // namespace

// The shipped model smooths; TrackerOptions::smoothing and sage_options.use_smoothing turn it
// off, and then the tracker gives the network's frames.
TEST(Smoothing, TheTrackerAndTheCApiSmoothAsTheModelSays) {
  const auto weights = en::read_model_weights(kShippedModel).config().smoothing.joint_weights;
  ASSERT_EQ(weights.size(), 22u) << "the shipped model carries model.smoothing";
  const std::vector<sage::BodyPose> on = tracker_bodies(true), off = tracker_bodies(false);
  double pelvis = 0;
  for (int f = 0; f < kTrackerFrames; ++f)
    for (int k = 0; k < 4; ++k)
      pelvis = std::max(pelvis, double(std::abs(on[size_t(f)].local_rotations[0][size_t(k)] -
                                                off[size_t(f)].local_rotations[0][size_t(k)])));
  EXPECT_GT(pelvis, 1e-4);

  sage_options options;
  sage_options_default(&options);
  EXPECT_EQ(options.use_smoothing, 1);
  for (int use_smoothing : {1, 0}) {
    options.backend = SAGE_BACKEND_GENERIC;
    options.use_ik = 0;
    options.use_smoothing = use_smoothing;
    sage_tracker* tracker = nullptr;
    ASSERT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_OK) << sage_last_error();
    const std::vector<sage::BodyPose>& expected = use_smoothing ? on : off;
    for (int i = 0; i < kTrackerFrames; ++i) {
      const auto c = sage::test::c_poses(swaying_poses(i));
      ASSERT_EQ(sage_tracker_push(tracker, i / 60.0, &c[0], &c[1], &c[2]), SAGE_OK);
      sage_body body;
      ASSERT_EQ(sage_tracker_get_body(tracker, &body), SAGE_OK);
      for (int j = 0; j < 22; ++j)
        for (int k = 0; k < 4; ++k)
          ASSERT_EQ(body.local_rotations[j][k], expected[size_t(i)].local_rotations[size_t(j)][size_t(k)])
              << "use_smoothing " << use_smoothing << ", frame " << i << ", joint " << j;
    }
    sage_tracker_destroy(tracker);
  }
}
