// What the C API refuses, rather than run with or mend in silence: threads beyond the machine,
// a gap limit that is not a number of seconds, timestamps no clock gives, and a body file
// written over the model it was measured with.
#include <gtest/gtest.h>

#include <cfloat>
#include <cmath>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "portable_fixtures.h"
#include "sage/sage.h"
#include "sage/tracker.h"
#include "standing_poses.h"
#include "test_util.h"

namespace {

using sage::test::kShippedModel;

// Creates a tracker on the shipped model with `options`; the status, the tracker destroyed.
sage_status create_status(const sage_options& options) {
  sage_tracker* tracker = nullptr;
  const sage_status status = sage_tracker_create(kShippedModel.c_str(), &options, &tracker);
  sage_tracker_destroy(tracker);
  return status;
}

sage_options default_options() {
  sage_options options;
  sage_options_default(&options);
  options.backend = SAGE_BACKEND_GENERIC;
  return options;
}

TEST(CApiRefusals, ThreadsBeyondTheMachinesCoresAreRefused) {
  const int cores = int(std::max(1u, std::thread::hardware_concurrency()));
  sage_options options = default_options();
  options.threads = 4096;
  EXPECT_EQ(create_status(options), SAGE_ERROR_INVALID_ARGUMENT);
  EXPECT_CONTAINS(sage_last_error(), "threads must be in [0, " + std::to_string(cores) + "]");
  EXPECT_CONTAINS(sage_last_error(), "got 4096");
  options.threads = cores + 1;
  EXPECT_EQ(create_status(options), SAGE_ERROR_INVALID_ARGUMENT);
  options.threads = -1;
  EXPECT_EQ(create_status(options), SAGE_ERROR_INVALID_ARGUMENT);
  options.threads = cores;
  EXPECT_EQ(create_status(options), SAGE_OK) << sage_last_error();
  options.threads = 0;  // one per core
  EXPECT_EQ(create_status(options), SAGE_OK) << sage_last_error();
}

TEST(CApiRefusals, MaxGapThatIsNoDurationIsRefusedNotReplaced) {
  sage_options options = default_options();
  for (float gap : {std::nanf(""), -1.0f, -INFINITY, INFINITY, 10.5f}) {
    options.max_gap_seconds = gap;
    EXPECT_EQ(create_status(options), SAGE_ERROR_INVALID_ARGUMENT) << gap;
    EXPECT_CONTAINS(sage_last_error(), "max_gap_seconds must be in (0, 10]");
  }
  for (float gap : {0.0f, 0.1f, 10.0f}) {  // 0: the default
    options.max_gap_seconds = gap;
    EXPECT_EQ(create_status(options), SAGE_OK) << gap << ": " << sage_last_error();
  }
}

TEST(CApiRefusals, TimestampNoClockGivesIsRefusedAndChangesNothing) {
  const sage_options options = default_options();
  sage_tracker* tracker = nullptr;
  ASSERT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_OK) << sage_last_error();
  const auto c = sage::test::c_poses(sage::test::standing_poses(0));
  ASSERT_EQ(sage_tracker_push(tracker, 100.0, &c[0], &c[1], &c[2]), SAGE_OK);
  for (double t : {DBL_MAX, -DBL_MAX, 1.0000001e10, -2e10, double(INFINITY), double(NAN)}) {
    EXPECT_EQ(sage_tracker_push(tracker, t, &c[0], &c[1], &c[2]), SAGE_ERROR_INVALID_ARGUMENT) << t;
    EXPECT_CONTAINS(sage_last_error(), "push: timestamp");
  }
  EXPECT_CONTAINS(sage_last_error(), "not finite");
  EXPECT_EQ(sage_tracker_push(tracker, DBL_MAX, &c[0], &c[1], &c[2]), SAGE_ERROR_INVALID_ARGUMENT);
  EXPECT_STREQ(sage_last_error(),
               "push: timestamp 1.79769e+308 s is beyond the 1e10 s a clock in seconds reaches (timestamps "
               "are in seconds)");
  // The refused pushes left the tracker where it was: the next frame is not stale.
  EXPECT_EQ(sage_tracker_push(tracker, 100.0 + 1 / 60.0, &c[0], &c[1], &c[2]), SAGE_OK);
  sage_body body;
  ASSERT_EQ(sage_tracker_get_body(tracker, &body), SAGE_OK);
  EXPECT_EQ(body.frame_index, 1);
  // The bound itself is a timestamp (a restart, after the gap).
  EXPECT_EQ(sage_tracker_push(tracker, 1e10, &c[0], &c[1], &c[2]), SAGE_RESTARTED);
  sage_tracker_destroy(tracker);
}

TEST(CApiRefusals, LastErrorStaysUntilTheNextFailedCall) {
  sage_options options = default_options();
  options.world = 7;
  sage_tracker* tracker = nullptr;
  ASSERT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_ERROR_INVALID_ARGUMENT);
  const char* message = sage_last_error();
  const std::string copy = message;
  options.world = SAGE_WORLD_AMASS;
  ASSERT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_OK);
  const auto c = sage::test::c_poses(sage::test::standing_poses(0));
  ASSERT_EQ(sage_tracker_push(tracker, 0.0, &c[0], &c[1], &c[2]), SAGE_OK);
  EXPECT_NE(sage_version(), nullptr);
  // Successful calls leave it: the same pointer, the same text.
  EXPECT_EQ(sage_last_error(), message);
  EXPECT_EQ(std::string(message), copy);
  sage_tracker_destroy(tracker);
}

// The body file written over the model it scales (by another spelling, or through a link)
// would destroy the model; refused before anything is read or written.
TEST(CApiRefusals, CalibrateNeverWritesOverTheModel) {
  sage::test::TempDir dir;
  const std::string model = dir.file("model.sage"), link = dir.file("link.sage");
  std::filesystem::copy_file(kShippedModel, model);
  std::filesystem::create_symlink(model, link);
  const std::string original = sage::test::read_bytes(model);
  std::vector<std::array<sage::TrackedPose, 3>> poses;
  std::vector<sage_pose> c_poses;
  for (int i = 0; i < 20; ++i) {
    poses.push_back(sage::test::standing_poses(i));
    for (const sage_pose& p : sage::test::c_poses(poses.back())) c_poses.push_back(p);
  }
  for (const std::string& body : {dir.path() + "/./model.sage", link}) {
    EXPECT_EQ(sage_calibrate(model.c_str(), SAGE_WORLD_AMASS, c_poses.data(), 20, body.c_str()),
              SAGE_ERROR_INVALID_ARGUMENT)
        << body;
    EXPECT_STREQ(sage_last_error(), ("calibrate_body: body_path " + body + ": is an input of this command (" +
                                     model + "); choose another output path")
                                        .c_str());
    EXPECT_CONTAINS(
        sage::test::error_of([&] { sage::calibrate_body(model, poses, sage::WorldConvention::Amass, body); }),
        "is an input of this command");
  }
  EXPECT_TRUE(sage::test::read_bytes(model) == original);
  EXPECT_TRUE(std::filesystem::is_symlink(link));
  // Another path is written as before.
  EXPECT_EQ(
      sage_calibrate(model.c_str(), SAGE_WORLD_AMASS, c_poses.data(), 20, dir.file("body.json").c_str()),
      SAGE_OK)
      << sage_last_error();
}

}  // namespace
