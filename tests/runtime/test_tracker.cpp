// The streaming tracker and its C API: streaming equals whole-sequence inference, resampling,
// robustness to bad timestamps, tracking loss and gaps, conventions, and the C error paths.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <cstdio>
#include <cstdlib>
#include <limits>

#include "../model/model_test_util.h"
#include "data/features.h"
#include "engine/backend.h"
#include "eval/export.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "io/bvh.h"
#include "io/model_file.h"
#include "io/npy.h"
#include "io/recording.h"
#include "model/model_loading.h"
#include "sage/error.h"
#include "sage/sage.h"
#include "sage/tracker.h"
#include "test_util.h"
#include "../eval/eval_fixtures.h"
#include "gltf_reader.h"

namespace {

using sage::test::TempDir;

at::Tensor test_offsets() {
  torch::manual_seed(3);
  at::Tensor offsets = torch::randn({22, 3}, torch::kDouble) * 0.1;
  offsets[0] = torch::tensor({0.0, 0.0, 0.9}, torch::kDouble);
  return offsets;
}

std::string make_model(const TempDir& dir) {
  sage::model::SageModel model(sage::test::tiny_model_config());
  sage::test::randomize_weights(*model, 11);
  nlohmann::json meta;
  at::Tensor offsets = test_offsets();
  for (int j = 0; j < 22; ++j)
    meta["skeleton_offsets"].push_back(
        {offsets[j][0].item<double>(), offsets[j][1].item<double>(), offsets[j][2].item<double>()});
  std::string path = dir.file("tiny.sage");
  sage::io::save_model_file(path, sage::model::model_file_of(*model, meta.dump()));
  return path;
}

// Observed joints (head, lwrist, rwrist) of a smooth synthetic motion at 60 fps, AMASS frame.
struct Motion {
  at::Tensor rotations;  // (T,3,3,3)
  at::Tensor positions;  // (T,3,3)
};

Motion synthetic_motion(int64_t frames) {
  at::Tensor t = torch::arange(frames, torch::kDouble) / 60.0;
  at::Tensor aa = torch::zeros({frames, 3, 3}, torch::kDouble);
  aa.select(2, 2) = 0.4 * torch::sin(2.0 * t).unsqueeze(1) + torch::tensor({0.0, 0.3, -0.3}, torch::kDouble);
  aa.select(2, 0) = 0.2 * torch::cos(3.0 * t).unsqueeze(1);
  at::Tensor pos = torch::zeros({frames, 3, 3}, torch::kDouble);
  pos.select(2, 0) = 0.1 * torch::sin(t).unsqueeze(1) + torch::tensor({0.0, 0.2, -0.2}, torch::kDouble);
  pos.select(2, 1) = 0.3 * t.unsqueeze(1);
  pos.select(2, 2) = torch::tensor({1.6, 1.0, 1.0}, torch::kDouble) + 0.05 * torch::cos(4.0 * t).unsqueeze(1);
  return {sage::geo::axis_angle_to_matrix(aa), pos};
}

sage::TrackedPose pose_of(const at::Tensor& R, const at::Tensor& p) {
  at::Tensor q = sage::geo::matrix_to_quaternion(R).to(torch::kDouble);
  sage::TrackedPose pose;
  for (int k = 0; k < 3; ++k) pose.position[k] = float(p[k].item<double>());
  pose.rotation = {float(q[1].item<double>()), float(q[2].item<double>()), float(q[3].item<double>()),
                   float(q[0].item<double>())};
  return pose;
}

sage::PushResult push_frame(sage::Tracker& tracker, double time, const Motion& m, int64_t i) {
  return tracker.push(time, pose_of(m.rotations[i][0], m.positions[i][0]),
                      pose_of(m.rotations[i][1], m.positions[i][1]),
                      pose_of(m.rotations[i][2], m.positions[i][2]));
}

double body_distance(const sage::BodyPose& a, const sage::BodyPose& b) {
  double worst = 0;
  for (int j = 0; j < 22; ++j)
    for (int k = 0; k < 3; ++k)
      worst = std::max(worst, double(std::abs(a.joint_positions[j][k] - b.joint_positions[j][k])));
  return worst;
}

// Joint positions the whole-sequence pipeline gives, placed as evaluation places them; with
// `ik`, locked to the tracked points and the feet to the floor as `sage infer` locks them.
at::Tensor whole_sequence_positions(const std::string& model_path, const Motion& m, bool ik) {
  auto model = sage::model::load_sage_model(model_path, torch::kCPU);
  // The model file rounds the synthetic poses through float32 quaternions like the tracker does.
  at::Tensor R = sage::geo::quaternion_to_matrix(
      sage::geo::matrix_to_quaternion(m.rotations).to(torch::kFloat).to(torch::kDouble));
  at::Tensor P = m.positions.to(torch::kFloat).to(torch::kDouble);
  at::Tensor sparse = sage::data::sparse_features(R, P).to(torch::kFloat);
  sage::model::InferenceOptions options;
  options.init_noise_sigma = 0.0;
  options.backend = "generic";  // float32 throughout: batched and single-window products round alike
  at::Tensor motion = model->infer_sequence(sparse, options);
  sage::geo::Skeleton skeleton;
  for (const char* name : sage::geo::smpl::kJointNames) skeleton.names.emplace_back(name);
  skeleton.parents.assign(sage::geo::smpl::kParents.begin(), sage::geo::smpl::kParents.end());
  skeleton.offsets = test_offsets();
  if (ik) motion = sage::eval::lock_to_sparse(skeleton, motion, sparse);
  if (ik) motion = sage::eval::lock_feet_to_floor(skeleton, motion, sparse);
  return sage::eval::place_motion(motion, P.select(1, 0), skeleton).positions;
}

TEST(Tracker, StreamingEqualsWholeSequenceInference) {
  TempDir dir;
  std::string path = make_model(dir);
  Motion m = synthetic_motion(45);
  for (bool ik : {false, true}) {
    SCOPED_TRACE(ik ? "with IK" : "without IK");
    at::Tensor expected = whole_sequence_positions(path, m, ik);
    sage::TrackerOptions options;
    options.backend = "generic";
    options.ik = ik;
    options.foot_lock = ik;
    sage::Tracker tracker(path, options);
    for (int64_t i = 0; i < 45; ++i) {
      EXPECT_EQ(push_frame(tracker, 10.0 + i / 60.0, m, i), sage::PushResult::Accepted);
      sage::BodyPose body;
      ASSERT_TRUE(tracker.latest(body));
      EXPECT_EQ(body.frame_index, i);
      for (int j = 0; j < 22; ++j)
        for (int k = 0; k < 3; ++k)
          ASSERT_NEAR(body.joint_positions[j][k], expected[i][j][k].item<double>(), 1e-4)
              << "frame " << i << " joint " << j;
    }
  }
}

TEST(Tracker, IkPutsTheWristsOnTheirTrackedPoses) {
  TempDir dir;
  std::string path = make_model(dir);
  // A human-sized body (arm reach 0.51 m, shoulders 0.24 m from the head) and wrists tracked
  // within 0.19 m of the head: reachable whatever torso the random network predicts.
  const std::string skeleton_path = dir.file("body.npz");
  auto skeleton = sage::test::smpl_like_skeleton();
  at::Tensor rest_pose = sage::geo::matrix_to_6d(torch::eye(3, torch::kDouble)).repeat({22});
  sage::eval::write_motion(skeleton_path, rest_pose.unsqueeze(0), torch::zeros({1, 3}, torch::kDouble),
                           skeleton, 60);
  Motion m = synthetic_motion(30);
  for (int64_t i = 0; i < 30; ++i)
    for (int k = 1; k < 3; ++k)
      m.positions[i][k] =
          m.positions[i][0] + torch::tensor({k == 1 ? 0.1 : -0.1, 0.05, -0.15}, torch::kDouble);
  sage::TrackerOptions options;
  options.skeleton_path = skeleton_path;
  sage::Tracker locked(path, options);
  options.ik = false;
  sage::Tracker predicted(path, options);
  double largest_correction = 0;
  for (int64_t i = 0; i < 30; ++i) {
    push_frame(locked, i / 60.0, m, i);
    push_frame(predicted, i / 60.0, m, i);
    sage::BodyPose a, b;
    ASSERT_TRUE(locked.latest(a));
    ASSERT_TRUE(predicted.latest(b));
    for (int k = 0; k < 3; ++k) {
      const int joint = k == 0 ? 15 : k == 1 ? 20 : 21;
      double error = 0, correction = 0;
      for (int c = 0; c < 3; ++c) {
        error += std::pow(a.joint_positions[joint][c] - m.positions[i][k][c].item<double>(), 2);
        correction += std::pow(a.joint_positions[joint][c] - b.joint_positions[joint][c], 2);
      }
      EXPECT_LT(std::sqrt(error), 1e-3) << "frame " << i << " joint " << joint;
      largest_correction = std::max(largest_correction, std::sqrt(correction));
    }
  }
  EXPECT_GT(largest_correction, 0.01);  // the network alone was off: the lock moved the wrists
}

TEST(Tracker, TimeIsKeptRelativeToTheFirstPush) {
  TempDir dir;
  std::string path = make_model(dir);
  Motion m = synthetic_motion(12);
  // Seconds since the epoch give the bodies of seconds since start.
  sage::Tracker from_zero(path), from_epoch(path);
  for (int64_t i = 0; i < 12; ++i) {
    EXPECT_EQ(push_frame(from_zero, i / 60.0, m, i), sage::PushResult::Accepted);
    EXPECT_EQ(push_frame(from_epoch, 1.7e9 + i / 60.0, m, i), sage::PushResult::Accepted);
    sage::BodyPose a, b;
    ASSERT_TRUE(from_zero.latest(a));
    ASSERT_TRUE(from_epoch.latest(b));
    EXPECT_EQ(a.frame_index, b.frame_index);
    EXPECT_LT(body_distance(a, b), 1e-6) << "push " << i;
    EXPECT_NEAR(b.timestamp - 1.7e9, a.timestamp, 1e-6);
  }
  // Nanoseconds passed as seconds, or absurd magnitudes, are refused and change nothing: kept,
  // one would make every later push stale.
  for (double start : {1.7e18, 1e300}) {
    sage::Tracker tracker(path);
    EXPECT_EQ(push_frame(tracker, 1.0, m, 0), sage::PushResult::Accepted);
    EXPECT_THROW(push_frame(tracker, start, m, 1), sage::Error);
    EXPECT_EQ(push_frame(tracker, 1.0 + 1 / 60.0, m, 1), sage::PushResult::Accepted);
    sage::BodyPose body;
    ASSERT_TRUE(tracker.latest(body));
    EXPECT_EQ(body.frame_index, 1);
  }
  sage::TrackerOptions options;
  options.max_gap_seconds = 1e9;  // would interpolate 6e10 frames across one gap
  EXPECT_THROW(sage::Tracker(path, options), sage::Error);
}

TEST(Tracker, ThirtyFpsPushesFillTheSixtyFpsGrid) {
  TempDir dir;
  sage::Tracker tracker(make_model(dir));
  Motion m = synthetic_motion(20);
  sage::BodyPose body;
  EXPECT_FALSE(tracker.latest(body));
  for (int64_t i = 0; i < 10; ++i) push_frame(tracker, i / 30.0, m, 2 * i);
  ASSERT_TRUE(tracker.latest(body));
  EXPECT_EQ(body.frame_index, 18);  // ticks 0..18 at 60 fps up to t = 9/30
  EXPECT_NEAR(body.timestamp, 9 / 30.0, 1e-9);
  // A push between ticks produces nothing new yet.
  EXPECT_EQ(push_frame(tracker, 9 / 30.0 + 0.005, m, 19), sage::PushResult::Buffered);
}

TEST(Tracker, TimestampsRoundedToFewDigitsGiveOneBodyPerPush) {
  // 60 Hz timestamps printed with 9 significant digits (e.g. 5.98333333 for 359/60) fall a few
  // nanoseconds short of their tick; each must still produce its own body.
  TempDir dir;
  sage::Tracker tracker(make_model(dir));
  Motion m = synthetic_motion(3);
  for (int64_t i = 0; i < 400; ++i) {
    char text[32];
    std::snprintf(text, sizeof text, "%.9g", 5.0 + double(i) / 60.0);
    ASSERT_EQ(push_frame(tracker, std::strtod(text, nullptr), m, i % 3), sage::PushResult::Accepted)
        << "push " << i << " at " << text;
    sage::BodyPose body;
    ASSERT_TRUE(tracker.latest(body));
    ASSERT_EQ(body.frame_index, i);
  }
}

TEST(Tracker, StaleTimestampsAreIgnoredAndChangeNothing) {
  TempDir dir;
  sage::Tracker tracker(make_model(dir));
  Motion m = synthetic_motion(5);
  push_frame(tracker, 1.0, m, 0);
  push_frame(tracker, 1.0 + 1 / 60.0, m, 1);
  sage::BodyPose before, after;
  tracker.latest(before);
  EXPECT_EQ(push_frame(tracker, 1.0 + 1 / 60.0, m, 4), sage::PushResult::IgnoredStale);
  EXPECT_EQ(push_frame(tracker, 0.5, m, 4), sage::PushResult::IgnoredStale);
  tracker.latest(after);
  EXPECT_EQ(after.frame_index, before.frame_index);
  EXPECT_EQ(body_distance(before, after), 0.0);
}

TEST(Tracker, LostDeviceHoldsItsLastPose) {
  TempDir dir;
  std::string path = make_model(dir);
  sage::Tracker lost(path), held(path);
  Motion m = synthetic_motion(6);
  for (int64_t i = 0; i < 6; ++i) {
    double t = i / 60.0;
    push_frame(held, t, m, i);
    auto left = pose_of(m.rotations[i][1], m.positions[i][1]);
    if (i >= 3) {
      left = pose_of(m.rotations[2][1], m.positions[2][1]);
      left.valid = false;
      left.position = {std::numeric_limits<float>::quiet_NaN(), 0, 0};  // ignored when invalid
    }
    lost.push(t, pose_of(m.rotations[i][0], m.positions[i][0]), left,
              pose_of(m.rotations[i][2], m.positions[i][2]));
  }
  sage::Tracker reference(path);
  for (int64_t i = 0; i < 6; ++i) {
    int64_t li = i >= 3 ? 2 : i;
    reference.push(i / 60.0, pose_of(m.rotations[i][0], m.positions[i][0]),
                   pose_of(m.rotations[li][1], m.positions[li][1]),
                   pose_of(m.rotations[i][2], m.positions[i][2]));
  }
  sage::BodyPose a, b, c;
  lost.latest(a);
  reference.latest(b);
  held.latest(c);
  EXPECT_LT(body_distance(a, b), 1e-6);
  EXPECT_GT(body_distance(a, c), 1e-4);  // holding really changed the input
}

TEST(Tracker, LongGapRestartsTheHistory) {
  TempDir dir;
  std::string path = make_model(dir);
  sage::Tracker tracker(path), fresh(path);
  Motion m = synthetic_motion(10);
  for (int64_t i = 0; i < 5; ++i) push_frame(tracker, i / 60.0, m, i);
  EXPECT_EQ(push_frame(tracker, 3.0, m, 9), sage::PushResult::Restarted);
  push_frame(fresh, 7.0, m, 9);
  sage::BodyPose a, b;
  tracker.latest(a);
  fresh.latest(b);
  EXPECT_LT(body_distance(a, b), 1e-6);
  EXPECT_EQ(a.frame_index, 5);
}

TEST(Tracker, ResetForgetsEverything) {
  TempDir dir;
  std::string path = make_model(dir);
  sage::Tracker tracker(path), fresh(path);
  Motion m = synthetic_motion(6);
  for (int64_t i = 0; i < 6; ++i) push_frame(tracker, i / 60.0, m, i);
  tracker.reset();
  sage::BodyPose a, b;
  EXPECT_FALSE(tracker.latest(a));
  push_frame(tracker, 0.0, m, 3);
  push_frame(fresh, 0.0, m, 3);
  tracker.latest(a);
  fresh.latest(b);
  EXPECT_EQ(a.frame_index, 0);
  EXPECT_LT(body_distance(a, b), 1e-6);
}

TEST(Tracker, OpenXRInputGivesTheAmassBodyInOpenXRAxes) {
  TempDir dir;
  std::string path = make_model(dir);
  sage::TrackerOptions amass_options, xr_options;
  amass_options.backend = xr_options.backend = "generic";  // float32: the two runs differ by rounding only
  xr_options.frame = sage::WorldConvention::OpenXR;
  sage::Tracker amass(path, amass_options), xr(path, xr_options);
  Motion m = synthetic_motion(8);
  at::Tensor xr_rot = sage::io::rotation_from_amass(m.rotations, sage::engine::World::OpenXR);
  at::Tensor xr_pos = sage::io::position_from_amass(m.positions, sage::engine::World::OpenXR);
  for (int64_t i = 0; i < 8; ++i) {
    push_frame(amass, i / 60.0, m, i);
    xr.push(i / 60.0, pose_of(xr_rot[i][0], xr_pos[i][0]), pose_of(xr_rot[i][1], xr_pos[i][1]),
            pose_of(xr_rot[i][2], xr_pos[i][2]));
  }
  sage::BodyPose a, x;
  amass.latest(a);
  xr.latest(x);
  for (int j = 0; j < 22; ++j) {
    // OpenXR (x, y, z) = AMASS (x, z, -y).
    EXPECT_NEAR(x.joint_positions[j][0], a.joint_positions[j][0], 1e-4);
    EXPECT_NEAR(x.joint_positions[j][1], a.joint_positions[j][2], 1e-4);
    EXPECT_NEAR(x.joint_positions[j][2], -a.joint_positions[j][1], 1e-4);
  }
}

TEST(Tracker, GlbOfItsBodiesReadsBackWhereTheyWere) {
  // In each convention, the file's joints (by the reader's own FK) are the bodies' joints in the
  // model's world turned y-up: OpenXR's own axes, AMASS (x, y, z) as (x, z, -y).
  TempDir dir;
  std::string path = make_model(dir);
  Motion m = synthetic_motion(10);
  for (sage::WorldConvention frame :
       {sage::WorldConvention::Amass, sage::WorldConvention::OpenXR, sage::WorldConvention::Unity}) {
    sage::TrackerOptions options;
    options.frame = frame;
    sage::Tracker tracker(path, options);
    const auto io_frame = static_cast<sage::engine::World>(frame);  // the same three, in order
    at::Tensor rot = sage::io::rotation_from_amass(m.rotations, io_frame);
    at::Tensor pos = sage::io::position_from_amass(m.positions, io_frame);
    std::vector<sage::BodyPose> bodies;
    for (int64_t i = 0; i < 10; ++i) {
      tracker.push(i / 60.0, pose_of(rot[i][0], pos[i][0]), pose_of(rot[i][1], pos[i][1]),
                   pose_of(rot[i][2], pos[i][2]));
      sage::BodyPose body;
      ASSERT_TRUE(tracker.latest(body));
      bodies.push_back(body);
    }
    const std::string glb = dir.file("bodies.glb");
    tracker.write_glb(glb, bodies);
    auto file = sage::test::parse_glb(sage::test::read_bytes(glb));
    auto motion = sage::test::glb_motion(file, 22);
    ASSERT_EQ(motion.positions.size(), bodies.size());
    EXPECT_EQ(motion.names[20], "l_wrist");
    EXPECT_NEAR(motion.times[1], 1 / 60.0, 1e-6);
    double worst = 0;
    for (size_t t = 0; t < bodies.size(); ++t)
      for (size_t j = 0; j < 22; ++j) {
        // The body in the model's (AMASS) world, from the caller's.
        const auto& p = bodies[t].joint_positions[j];
        at::Tensor amass = sage::io::position_to_amass(
            torch::tensor({double(p[0]), double(p[1]), double(p[2])}, torch::kDouble).view({1, 3}),
            io_frame)[0];
        const double want[3] = {amass[0].item<double>(), amass[2].item<double>(), -amass[1].item<double>()};
        for (size_t k = 0; k < 3; ++k) worst = std::max(worst, std::abs(motion.positions[t][j][k] - want[k]));
      }
    EXPECT_LT(worst, 1e-3) << "convention " << int(frame);
  }
  sage::Tracker tracker(path);
  try {
    tracker.write_glb(dir.file("none.glb"), {});
    FAIL() << "wrote a motion of no frames";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("none.glb: glTF export: no bodies"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(std::filesystem::exists(dir.file("none.glb")));
}

TEST(Tracker, NonFiniteInputIsRejectedWithItsName) {
  TempDir dir;
  sage::Tracker tracker(make_model(dir));
  Motion m = synthetic_motion(2);
  auto head = pose_of(m.rotations[0][0], m.positions[0][0]);
  head.position[1] = std::numeric_limits<float>::infinity();
  auto wrist = pose_of(m.rotations[0][1], m.positions[0][1]);
  try {
    tracker.push(0.0, head, wrist, wrist);
    FAIL() << "expected sage::Error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("head"), std::string::npos) << e.what();
  }
  sage::BodyPose body;
  EXPECT_FALSE(tracker.latest(body));
  // Finite but absurd: 1e22 m is no tracked space; the tracker stays usable.
  head = pose_of(m.rotations[0][0], m.positions[0][0]);
  head.position[0] = 1e22f;
  try {
    tracker.push(0.0, head, wrist, wrist);
    FAIL() << "expected sage::Error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("head position"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(tracker.latest(body));
  head.position[0] = m.positions[0][0][0].item<float>();
  EXPECT_EQ(tracker.push(0.0, head, wrist, wrist), sage::PushResult::Accepted);
  ASSERT_TRUE(tracker.latest(body));
  for (const auto& p : body.joint_positions)
    for (float v : p) EXPECT_TRUE(std::isfinite(v));
  sage::TrackerOptions options;
  options.init_noise_sigma = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(sage::Tracker(make_model(dir), options), sage::Error);
}

TEST(CApi, ErrorPathsGiveCodesAndMessages) {
  TempDir dir;
  sage_tracker* tracker = reinterpret_cast<sage_tracker*>(0x1);
  EXPECT_EQ(sage_tracker_create(dir.file("missing.sage").c_str(), nullptr, &tracker), SAGE_ERROR_FILE);
  EXPECT_EQ(tracker, nullptr);
  EXPECT_NE(std::string(sage_last_error()).find("missing.sage"), std::string::npos);

  std::string future = dir.file("future.sage");
  sage::io::write_npz(future, {{"format_version", torch::tensor(int64_t(99))}},
                      {{"format", "sage-model"}, {"config", "{}"}, {"meta", "{}"}});
  EXPECT_EQ(sage_tracker_create(future.c_str(), nullptr, &tracker), SAGE_ERROR_MODEL_VERSION);
  EXPECT_NE(std::string(sage_last_error()).find("version"), std::string::npos);

  EXPECT_EQ(sage_tracker_create(nullptr, nullptr, &tracker), SAGE_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(sage_tracker_push(nullptr, 0, nullptr, nullptr, nullptr), SAGE_ERROR_INVALID_ARGUMENT);

  // Empty, truncated or inconsistent model files are file problems, as is a missing skeleton;
  // the codes come from the error's kind, whatever the message says.
  std::string path = make_model(dir);
  const std::string bytes = sage::test::read_bytes(path);
  const std::string empty = dir.file("empty.sage"), cut = dir.file("cut.sage");
  sage::test::write_bytes(empty, "");
  sage::test::write_bytes(cut, bytes.substr(0, bytes.size() / 2));
  std::string wrong = dir.file("wrong.sage");
  sage::io::write_npz(
      wrong, {{"format_version", torch::tensor(sage::format::kModelFormatVersion)}},
      {{"format", "sage-model"}, {"config", "{\"model\": {\"joints\": -3}}"}, {"meta", "{}"}});
  for (const std::string& damaged : {empty, cut, wrong}) {
    EXPECT_EQ(sage_tracker_create(damaged.c_str(), nullptr, &tracker), SAGE_ERROR_FILE) << damaged;
    EXPECT_NE(std::string(sage_last_error()).find(damaged), std::string::npos) << sage_last_error();
  }
  sage_options options;
  sage_options_default(&options);
  const std::string no_skeleton = dir.file("no-skeleton.npz");
  options.skeleton_path = no_skeleton.c_str();
  EXPECT_EQ(sage_tracker_create(path.c_str(), &options, &tracker), SAGE_ERROR_FILE);
  EXPECT_NE(std::string(sage_last_error()).find("no-skeleton.npz: no such file"), std::string::npos)
      << sage_last_error();
  EXPECT_STREQ(sage_status_string(SAGE_ERROR_FILE),
               "a file missing, unreadable or damaged (model or skeleton)");
  sage_options_default(&options);
  options.world = 7;
  EXPECT_EQ(sage_tracker_create(path.c_str(), &options, &tracker), SAGE_ERROR_INVALID_ARGUMENT);
  sage_options_default(&options);
  options.backend = 7;
  EXPECT_EQ(sage_tracker_create(path.c_str(), &options, &tracker), SAGE_ERROR_INVALID_ARGUMENT);
  EXPECT_NE(std::string(sage_last_error()).find("options.backend"), std::string::npos);
  // SAGE_BACKEND_AVX2 is the engine's avx2: it runs where the CPU has AVX2 and FMA, and
  // elsewhere creation fails naming what the CPU lacks.
  sage_options_default(&options);
  options.backend = SAGE_BACKEND_AVX2;
  if (sage::engine::backend_available(sage::engine::Backend::Avx2)) {
    ASSERT_EQ(sage_tracker_create(path.c_str(), &options, &tracker), SAGE_OK) << sage_last_error();
    sage_tracker_destroy(tracker);
  } else {
    EXPECT_NE(sage_tracker_create(path.c_str(), &options, &tracker), SAGE_OK);
    EXPECT_NE(std::string(sage_last_error()).find("backend 'avx2' needs a CPU with AVX2 and FMA"),
              std::string::npos)
        << sage_last_error();
  }
  sage_options_default(&options);
  ASSERT_EQ(sage_tracker_create(path.c_str(), &options, &tracker), SAGE_OK) << sage_last_error();
  sage_body body;
  EXPECT_EQ(sage_tracker_get_body(tracker, &body), SAGE_ERROR_NOT_READY);
  sage_pose pose = {{0, 0, 1.6f}, {0, 0, 0, 0}, 1};  // zero quaternion
  EXPECT_EQ(sage_tracker_push(tracker, 0, &pose, &pose, &pose), SAGE_ERROR_INVALID_ARGUMENT);
  EXPECT_NE(std::string(sage_last_error()).find("zero quaternion"), std::string::npos);
  sage_tracker_destroy(tracker);
}

TEST(CApi, MatchesTheCppTracker) {
  TempDir dir;
  std::string path = make_model(dir);
  sage::Tracker cpp(path);
  sage_tracker* c = nullptr;
  ASSERT_EQ(sage_tracker_create(path.c_str(), nullptr, &c), SAGE_OK) << sage_last_error();
  Motion m = synthetic_motion(4);
  for (int64_t i = 0; i < 4; ++i) {
    push_frame(cpp, i / 60.0, m, i);
    sage_pose poses[3];
    for (int d = 0; d < 3; ++d) {
      auto p = pose_of(m.rotations[i][d], m.positions[i][d]);
      for (int k = 0; k < 3; ++k) poses[d].position[k] = p.position[k];
      for (int k = 0; k < 4; ++k) poses[d].rotation[k] = p.rotation[k];
      poses[d].valid = 1;
    }
    EXPECT_EQ(sage_tracker_push(c, i / 60.0, &poses[0], &poses[1], &poses[2]), SAGE_OK);
  }
  EXPECT_EQ(sage_tracker_push(c, 0.0, nullptr, nullptr, nullptr), SAGE_ERROR_INVALID_ARGUMENT);
  sage::BodyPose expected;
  cpp.latest(expected);
  sage_body body;
  ASSERT_EQ(sage_tracker_get_body(c, &body), SAGE_OK);
  EXPECT_EQ(body.frame_index, expected.frame_index);
  for (int j = 0; j < 22; ++j)
    for (int k = 0; k < 3; ++k) EXPECT_EQ(body.joint_positions[j][k], expected.joint_positions[j][k]);
  int32_t parents[22];
  float offsets[66];
  ASSERT_EQ(sage_tracker_get_skeleton(c, parents, offsets), SAGE_OK);
  EXPECT_EQ(parents[0], -1);
  EXPECT_EQ(parents[15], 12);
  EXPECT_NEAR(offsets[2], 0.9f, 1e-6);
  EXPECT_STREQ(sage_joint_name(15), "head");
  EXPECT_EQ(sage_joint_name(22), nullptr);
  sage_tracker_destroy(c);
}

}  // namespace

namespace {

// The C replay example's BVH, read back by the project's BVH reader and forward kinematics (an
// independent path), against the bodies the tracker gives for the same recording: y-up, every
// joint in its place to 1 mm.
TEST(Replay, BvhReadsBackAsTheTrackersBodies) {
  TempDir dir;
  std::string model = make_model(dir);
  Motion m = synthetic_motion(30);
  const std::string recording = dir.file("rec.csv"), bvh = dir.file("replay.bvh");
  // The replay's own CSV columns, written so that every value parses back to the very float
  // pushed below (the model's output is compared, so its inputs must be identical).
  {
    std::ofstream csv(recording);
    csv << "timestamp,head,left,right\n";
    for (int64_t i = 0; i < 30; ++i) {
      char text[64];
      std::snprintf(text, sizeof text, "%.17g", i / 60.0);
      csv << text;
      for (int d = 0; d < 3; ++d) {
        sage::TrackedPose pose = pose_of(m.rotations[i][d], m.positions[i][d]);
        for (float v : pose.position) std::snprintf(text, sizeof text, ",%.9g", v), csv << text;
        for (float v : pose.rotation) std::snprintf(text, sizeof text, ",%.9g", v), csv << text;
      }
      csv << "\n";
    }
  }
  const std::string replay = (std::filesystem::path(SAGE_BINARY).parent_path() / "sage_replay").string();
  // As many threads as this process (test_main): the products' sums then round alike.
  auto run =
      sage::test::run_command("OMP_NUM_THREADS=2 " + replay + " " + model + " " + recording + " " + bvh);
  ASSERT_EQ(run.exit_code, 0) << run.out;

  sage::Tracker tracker(model);
  std::vector<sage::BodyPose> bodies;
  for (int64_t i = 0; i < 30; ++i) {
    ASSERT_EQ(push_frame(tracker, i / 60.0, m, i), sage::PushResult::Accepted);
    sage::BodyPose body;
    ASSERT_TRUE(tracker.latest(body));
    bodies.push_back(body);
  }
  auto motion = sage::io::read_bvh(bvh);
  ASSERT_EQ(motion.num_frames(), 30);
  at::Tensor positions = motion.joint_positions();  // (T,J,3) in file order
  double worst = 0;
  for (size_t file_joint = 0; file_joint < motion.joints.size(); ++file_joint) {
    const auto& names = sage::geo::smpl::kJointNames;
    const int j = int(std::find(names.begin(), names.end(), motion.joints[file_joint].name) - names.begin());
    ASSERT_LT(j, 22) << motion.joints[file_joint].name;
    for (int64_t t = 0; t < 30; ++t) {
      const auto& p = bodies[size_t(t)].joint_positions[size_t(j)];
      const double expected[3] = {p[0], p[2], -p[1]};  // AMASS z-up -> BVH y-up
      for (int k = 0; k < 3; ++k)
        worst = std::max(worst, std::abs(positions[t][int64_t(file_joint)][k].item<double>() - expected[k]));
    }
  }
  std::printf("replay bvh read back: worst joint position error %.3g m\n", worst);
  EXPECT_LT(worst, 1e-3);
}

}  // namespace
