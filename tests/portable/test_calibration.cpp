// The user's body (engine/calibration.h, sage::calibrate_body, sage_calibrate): measured from
// tracked poses of a body of known size, written, read back, and used by the tracker.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <cstdio>
#include <fstream>
#include <vector>

#include "portable_fixtures.h"
#include "core/files.h"
#include "engine/calibration.h"
#include "engine/t_pose.h"
#include "lying_body.h"
#include "sage/error.h"
#include "sage/sage.h"
#include "sage/tracker.h"

namespace en = sage::engine;

namespace {

using sage::test::kShippedModel;

std::string temp_path(const std::string& name) { return testing::TempDir() + "/sage_calibration_" + name; }

using sage::test::lying_ik_body;

// A user `body` standing upright (AMASS: z up, floor at 0): head at its standing head height,
// wrists by the hips (arms down), or in its T-pose (arms out at shoulder height).
struct Samples {
  std::vector<en::Vec3> head, left, right;
};
Samples standing(const en::Body& body, bool t_pose, int count = 30) {
  const en::TPose pose = en::t_pose(body);
  std::array<en::Vec3, 22> rest;  // SMPL axes (x left, y up, z forward) -> AMASS (x, -z, y)
  for (size_t j = 0; j < 22; ++j) {
    const int p = pose.body.parents[j];
    rest[j] = p < 0 ? en::Vec3{0, 0, 0} : en::add(rest[size_t(p)], pose.body.offsets[j]);
  }
  const double lift = en::standing_head_height(body) - rest[15][1];
  auto amass = [&](const en::Vec3& v) { return en::Vec3{v[0], -v[2], v[1] + lift}; };
  Samples s;
  for (int i = 0; i < count; ++i) {
    const double sway = 0.01 * std::sin(0.3 * i);
    s.head.push_back(en::add(amass(rest[15]), {sway, 0, 0}));
    if (t_pose) {
      s.left.push_back(amass(rest[20]));
      s.right.push_back(amass(rest[21]));
    } else {
      s.left.push_back(amass(en::add(rest[1], {0.05, 0, 0})));
      s.right.push_back(amass(en::add(rest[2], {-0.05, 0, 0})));
    }
  }
  return s;
}

en::BodyCalibration calibrate(const en::Body& model, const Samples& s) {
  return en::calibrate_body(model, s.head.data(), s.left.data(), s.right.data(), int64_t(s.head.size()),
                            "test");
}

}  // namespace

TEST(Calibration, StandingMeasuresTheHeightAndScalesTheArmsWithIt) {
  const en::Body model = lying_ik_body();
  for (double scale : {0.9, 1.1}) {
    en::BodyCalibration user;
    user.scale = user.arm_scale = scale;
    const auto c = calibrate(model, standing(en::scaled_body(model, user), false));
    EXPECT_NEAR(c.scale, scale, 1e-3) << scale;  // the sway moves the head a little
    EXPECT_FALSE(c.arms_measured);
    EXPECT_EQ(c.arm_scale, c.scale);
    EXPECT_NEAR(c.head_height, scale * en::standing_head_height(model), 1e-3);
    EXPECT_EQ(c.samples, 30);
  }
}

TEST(Calibration, ATPoseMeasuresTheArms) {
  const en::Body model = lying_ik_body();
  en::BodyCalibration user;
  user.scale = 0.95;
  user.arm_scale = 1.1;  // long arms for the height
  const auto c = calibrate(model, standing(en::scaled_body(model, user), true));
  EXPECT_TRUE(c.arms_measured);
  EXPECT_NEAR(c.scale, 0.95, 1e-3);
  EXPECT_NEAR(c.arm_scale, 1.1, 2e-3);
  EXPECT_NEAR(c.wrist_span, en::t_pose_wrist_span(en::scaled_body(model, user)), 1e-9);
}

// A measurement outside what read_body_file takes is refused when it is made, not written.
TEST(Calibration, ScalesABodyFileCannotHoldAreRefused) {
  const en::Body model = lying_ik_body();
  auto error = [&](double scale, double arm_scale) {
    en::BodyCalibration user;
    user.scale = scale;
    user.arm_scale = arm_scale;
    try {
      calibrate(model, standing(en::scaled_body(model, user), true));
    } catch (const sage::Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const std::string tall = error(3.5, 3.5);
  EXPECT_EQ(tall.rfind("test: the tracked head is ", 0), 0u) << tall;
  EXPECT_NE(tall.find("the body x3.5 of the model's"), std::string::npos) << tall;
  EXPECT_NE(tall.find("outside [0.2, 3] (is the floor at height 0 and the user standing?)"),
            std::string::npos)
      << tall;
  const std::string arms = error(1, 5);
  EXPECT_EQ(arms.rfind("test: the wrists are ", 0), 0u) << arms;
  EXPECT_NE(arms.find("outside [0.2, 3]"), std::string::npos) << arms;
  EXPECT_EQ(error(2.9, 2.9), "no error");
}

TEST(Calibration, ScaledBodyScalesTheArmBonesOnTheirOwn) {
  const en::Body model = lying_ik_body();
  en::BodyCalibration c;
  c.scale = 0.9;
  c.arm_scale = 1.2;
  const en::Body body = en::scaled_body(model, c);
  for (size_t j = 0; j < 22; ++j) {
    const double want = (j >= 18) ? 1.2 : 0.9;
    for (size_t k = 0; k < 3; ++k) EXPECT_DOUBLE_EQ(body.offsets[j][k], want * model.offsets[j][k]) << j;
  }
  EXPECT_NEAR(en::standing_head_height(body), 0.9 * en::standing_head_height(model), 1e-12);
  EXPECT_NEAR(en::standing_foot_height(model) / en::standing_head_height(model),
              en::kStandingFootShare / (1 + en::kStandingFootShare), 1e-12);
}

TEST(Calibration, BodyFileReadsBackAndBadOnesNameTheField) {
  const en::Body model = lying_ik_body();
  en::BodyCalibration user;
  user.scale = user.arm_scale = 0.9;
  const auto c = calibrate(model, standing(en::scaled_body(model, user), false));
  const std::string path = temp_path("body.json");
  sage::write_file_atomic(path, en::body_file_json(c, "model.sage", "standing.csv"));
  // An independent reader: the JSON as written.
  std::ifstream in(path);
  const auto doc = nlohmann::json::parse(in);
  EXPECT_EQ(doc["format"], "sage-body");
  EXPECT_EQ(doc["source"], "standing.csv");
  EXPECT_EQ(doc["model"], "model.sage");
  EXPECT_NEAR(doc["scale"].get<double>(), c.scale, 1e-15);
  EXPECT_NEAR(doc["head_height_m"].get<double>(), c.head_height, 1e-15);
  EXPECT_EQ(doc["arms_measured"], false);
  const auto back = en::read_body_file(path);
  EXPECT_EQ(back.scale, c.scale);
  EXPECT_EQ(back.arm_scale, c.arm_scale);

  auto expect_error = [&](const std::string& text, const std::string& part) {
    sage::write_file_atomic(path, text);
    try {
      en::read_body_file(path);
      ADD_FAILURE() << "expected an error for " << text;
    } catch (const sage::Error& e) {
      EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
    }
  };
  expect_error("{\"arm_scale\": 1}", "[scale]");
  expect_error("{\"scale\": 0, \"arm_scale\": 1}", "[scale]: expected a scale in [0.2, 3], got 0");
  expect_error("{\"scale\": 1e-300, \"arm_scale\": 1}", "[scale]: expected a scale in [0.2, 3], got 1e-300");
  expect_error("{\"scale\": 1, \"arm_scale\": 3.5}", "[arm_scale]: expected a scale in [0.2, 3], got 3.5");
  expect_error("{\"scale\": 1, \"arm_scale\": \"long\"}", "[arm_scale]");
  expect_error("not json", "not a body file");
  std::remove(path.c_str());
}

TEST(Calibration, RefusesSamplesItCannotUse) {
  const en::Body model = lying_ik_body();
  EXPECT_THROW(en::calibrate_body(model, nullptr, nullptr, nullptr, 0, "test"), sage::Error);
  Samples s = standing(model, false, 3);
  s.left[1][0] = std::nan("");
  EXPECT_THROW(calibrate(model, s), sage::Error);
  Samples floor = standing(model, false, 3);
  for (auto& h : floor.head) h[2] = 0.1;  // no floor at 0: a seated or floor-less space
  try {
    calibrate(model, floor);
    ADD_FAILURE() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("floor"), std::string::npos) << e.what();
  }
}

// The C++ call and the C API write the same body file from the same poses, and a tracker given
// it has the model's skeleton scaled by the measured factor, its head still on the headset.
TEST(Calibration, TrackerAndCApiTakeTheBodyFile) {
  sage::Tracker plain(kShippedModel);
  // A user 0.9 times the model's body, standing (AMASS frame, as pushed).
  const auto model_offsets = plain.skeleton_offsets();
  std::vector<std::array<sage::TrackedPose, 3>> poses(20);
  std::vector<sage_pose> c_poses;
  for (size_t i = 0; i < poses.size(); ++i) {
    poses[i][0].position = {0.0f, 0.0f, 1.22f};
    poses[i][1].position = {0.15f, 0.0f, 0.8f};
    poses[i][2].position = {-0.15f, 0.0f, 0.8f};
    for (const auto& p : poses[i]) {
      sage_pose c{};
      std::copy(p.position.begin(), p.position.end(), c.position);
      std::copy(p.rotation.begin(), p.rotation.end(), c.rotation);
      c.valid = 1;
      c_poses.push_back(c);
    }
  }
  const std::string cpp_path = temp_path("cpp.json"), c_path = temp_path("c.json");
  const auto m = sage::calibrate_body(kShippedModel, poses, sage::WorldConvention::Amass, cpp_path);
  ASSERT_EQ(sage_calibrate(kShippedModel.c_str(), SAGE_WORLD_AMASS, c_poses.data(), int32_t(poses.size()),
                           c_path.c_str()),
            SAGE_OK)
      << sage_last_error();
  EXPECT_EQ(sage::read_file(cpp_path), sage::read_file(c_path));
  EXPECT_NEAR(m.head_height, 1.22, 1e-6);
  EXPECT_FALSE(m.arms_measured);
  EXPECT_GT(m.scale, 0.8);
  EXPECT_LT(m.scale, 1.0);

  sage::TrackerOptions options;
  options.body_path = cpp_path;
  sage::Tracker scaled(kShippedModel, options);
  const auto offsets = scaled.skeleton_offsets();
  for (size_t j = 1; j < 22; ++j)
    for (size_t k = 0; k < 3; ++k) EXPECT_NEAR(offsets[j][k], m.scale * model_offsets[j][k], 1e-6) << j;
  for (int i = 0; i < 4; ++i) scaled.push(i / 60.0, poses[0][0], poses[0][1], poses[0][2]);
  sage::BodyPose body;
  ASSERT_TRUE(scaled.latest(body));
  for (size_t k = 0; k < 3; ++k) EXPECT_NEAR(body.joint_positions[15][k], poses[0][0].position[k], 1e-4);

  // The C API's option reads the same file; a bad call names what is wrong.
  sage_options c_options;
  sage_options_default(&c_options);
  EXPECT_EQ(c_options.body_path, nullptr);
  c_options.body_path = c_path.c_str();
  sage_tracker* tracker = nullptr;
  ASSERT_EQ(sage_tracker_create(kShippedModel.c_str(), &c_options, &tracker), SAGE_OK) << sage_last_error();
  int32_t parents[22];
  float c_offsets[66];
  ASSERT_EQ(sage_tracker_get_skeleton(tracker, parents, c_offsets), SAGE_OK);
  for (size_t j = 1; j < 22; ++j)
    for (size_t k = 0; k < 3; ++k) EXPECT_NEAR(c_offsets[j * 3 + k], offsets[j][k], 1e-6) << j;
  sage_tracker_destroy(tracker);
  EXPECT_EQ(sage_calibrate(kShippedModel.c_str(), SAGE_WORLD_AMASS, c_poses.data(), 0, c_path.c_str()),
            SAGE_ERROR_INVALID_ARGUMENT);
  c_options.body_path = "/nonexistent/body.json";
  EXPECT_EQ(sage_tracker_create(kShippedModel.c_str(), &c_options, &tracker), SAGE_ERROR_FILE);
  EXPECT_NE(std::string(sage_last_error()).find("/nonexistent/body.json"), std::string::npos);
  std::remove(cpp_path.c_str());
  std::remove(c_path.c_str());
}
