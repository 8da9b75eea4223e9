// The engine, the tracker and the C API without LibTorch, on the shipped model: what must hold
// on every platform the engine builds for (arm64 under qemu included, scripts/arm64.sh). The
// networks themselves are checked against LibTorch in tests/engine/ (x86).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "portable_fixtures.h"
#include "engine/backend.h"
#include "engine/geometry.h"
#include "format/model_archive.h"
#include "format/npy_format.h"
#include "sage/error.h"
#include "sage/sage.h"
#include "sage/tracker.h"
#include "standing_poses.h"

namespace en = sage::engine;

namespace {

using sage::test::kShippedModel;
constexpr int kFrames = 24;  // past the 20-frame window; short for qemu

double distance(const std::array<float, 3>& a, const sage::TrackedPose& b) {
  double s = 0;
  for (int k = 0; k < 3; ++k) s += (a[k] - b.position[k]) * (a[k] - b.position[k]);
  return std::sqrt(s);
}

// A person standing, hands together in front of the chest (within reach of either shoulder),
// the right one circling; AMASS frame (z up), 60 fps.
std::array<sage::TrackedPose, 3> poses_at(int frame) {
  const double t = frame / 60.0;
  std::array<sage::TrackedPose, 3> p;
  p[0].position = {0.0f, 0.0f, 1.62f};
  p[0].rotation = {0, 0, float(std::sin(0.1 * t)), float(std::cos(0.1 * t))};
  p[1].position = {0.05f, 0.2f, 1.3f};
  p[2].position = {-0.05f, float(0.2 + 0.04 * std::sin(4 * t)), float(1.3 + 0.04 * std::cos(4 * t))};
  return p;
}

// The bodies of kFrames pushes, once per backend and IK setting (qemu is slow).
const std::vector<sage::BodyPose>& run_tracker(const std::string& backend, bool ik) {
  static std::map<std::pair<std::string, bool>, std::vector<sage::BodyPose>> runs;
  auto found = runs.find({backend, ik});
  if (found != runs.end()) return found->second;
  sage::TrackerOptions options;
  options.backend = backend;
  options.ik = ik;
  options.threads = 1;
  sage::Tracker tracker(kShippedModel, options);
  std::vector<sage::BodyPose> bodies;
  for (int i = 0; i < kFrames; ++i) {
    auto p = poses_at(i);
    EXPECT_EQ(tracker.push(i / 60.0, p[0], p[1], p[2]), sage::PushResult::Accepted);
    sage::BodyPose body;
    EXPECT_TRUE(tracker.latest(body));
    bodies.push_back(body);
  }
  return runs[{backend, ik}] = bodies;
}

double largest_position_difference(const std::vector<sage::BodyPose>& a,
                                   const std::vector<sage::BodyPose>& b) {
  double worst = 0;
  for (size_t f = 0; f < a.size(); ++f)
    for (int j = 0; j < 22; ++j)
      for (int k = 0; k < 3; ++k)
        worst = std::max(worst, double(std::fabs(a[f].joint_positions[j][k] - b[f].joint_positions[j][k])));
  return worst;
}

TEST(Portable, GenericBackendRunsEverywhere) {
  EXPECT_TRUE(en::backend_available(en::Backend::Generic));
  EXPECT_EQ(en::available_backends().front(), en::Backend::Generic);
#if defined(__aarch64__)
  EXPECT_EQ(en::best_backend(), en::Backend::Neon);
#elif !defined(__x86_64__)
  EXPECT_EQ(en::best_backend(), en::Backend::Generic);  // the other kernels are x86 and arm64 only
#endif
}

TEST(Portable, QuaternionsAndSixDRoundTrip) {
  const en::Quat q{0.8, -0.2, 0.5, 0.26};
  const en::Mat3 R = en::quaternion_to_matrix(q);
  const en::Quat back = en::matrix_to_quaternion(R);
  const double n = std::sqrt(0.8 * 0.8 + 0.2 * 0.2 + 0.5 * 0.5 + 0.26 * 0.26);
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(back[size_t(i)], q[size_t(i)] / n, 1e-12);
  double d6[6];
  en::matrix_to_6d(R, d6);
  const en::Mat3 R2 = en::sixd_to_matrix(d6);
  for (int i = 0; i < 9; ++i) EXPECT_NEAR(R2[size_t(i)], R[size_t(i)], 1e-12);
  const en::Quat half = en::slerp({1, 0, 0, 0}, {0, 0, 0, 1}, 0.5);  // halfway to a half turn about z
  EXPECT_NEAR(half[0], std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(half[3], std::sqrt(0.5), 1e-12);
}

// The model file's header alone: the configuration and meta the whole read gives, no arrays,
// and the same error for a file that is not there.
TEST(Portable, ModelHeaderIsTheWholeReadsWithoutArrays) {
  const auto whole = sage::format::read_model_archive(kShippedModel);
  const auto header = sage::format::read_model_header(kShippedModel);
  EXPECT_EQ(header.config_json, whole.config_json);
  EXPECT_EQ(header.meta_json, whole.meta_json);
  EXPECT_NE(header.meta_json.find("skeleton_offsets"), std::string::npos);
  EXPECT_TRUE(header.arrays.empty());
  EXPECT_FALSE(whole.arrays.empty());
  try {
    sage::format::read_model_header(kShippedModel + ".missing");
    FAIL() << "a missing file was read";
  } catch (const sage::Error& e) {
    EXPECT_EQ(e.kind(), sage::ErrorKind::File);
    EXPECT_NE(std::string(e.what()).find(kShippedModel + ".missing"), std::string::npos) << e.what();
  }
}

TEST(Portable, NpyFloatsReadBackExactly) {
  const std::vector<float> values{1.5f, -2.25f, 1e-3f, 65504.0f, -0.0f, 3.0f};
  std::string data(reinterpret_cast<const char*>(values.data()), values.size() * 4);
  const auto parsed = sage::format::parse_npy_array(sage::format::npy_bytes("<f4", {2, 3}, data), "a.npy");
  EXPECT_EQ(parsed.shape, (std::vector<int64_t>{2, 3}));
  EXPECT_EQ(sage::format::npy_float32(parsed, "a.npy"), values);
  // float16 (1.5, -2, 65504) converts exactly.
  const std::string half("\x00\x3e\x00\xc0\xff\x7b", 6);
  const auto h = sage::format::parse_npy_array(sage::format::npy_bytes("<f2", {3}, half), "h.npy");
  EXPECT_EQ(sage::format::npy_float32(h, "h.npy"), (std::vector<float>{1.5f, -2.0f, 65504.0f}));
  try {
    sage::format::parse_npy_array(sage::format::npy_bytes("<f4", {2, 4}, data), "short.npy");
    FAIL() << "accepted a header claiming more data than the file has";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("short.npy: data size mismatch"), std::string::npos) << e.what();
  }
}

TEST(Portable, TrackerPutsHeadAndHandsOnTheTrackedPoints) {
  // The lock's geometry is tested in tests/geometry/; here, that it works end to end on the
  // shipped body (arm reach 0.47 m): head and wrists on their points (within reach: exactly),
  // far closer than unlocked.
  const std::vector<sage::BodyPose>& locked = run_tracker("generic", /*ik=*/true);
  const std::vector<sage::BodyPose>& free = run_tracker("generic", /*ik=*/false);
  double wrists_locked = 0, wrists_free = 0;
  for (int f = 0; f < kFrames; ++f) {
    const auto p = poses_at(f);
    EXPECT_LT(distance(locked[size_t(f)].joint_positions[15], p[0]), 1e-4) << "head, frame " << f;
    for (int side = 0; side < 2; ++side) {
      const double d = distance(locked[size_t(f)].joint_positions[20 + side], p[size_t(1 + side)]);
      EXPECT_LT(d, 1e-3) << (side ? "right" : "left") << " wrist, frame " << f;
      wrists_locked += d / (2 * kFrames);
      wrists_free +=
          distance(free[size_t(f)].joint_positions[20 + side], p[size_t(1 + side)]) / (2 * kFrames);
    }
    // The feet stay below the hips, on a standing body.
    EXPECT_LT(locked[size_t(f)].joint_positions[10][2], locked[size_t(f)].joint_positions[0][2]);
  }
  EXPECT_LT(wrists_locked, wrists_free / 4) << "mean wrist distance, metres";
}

TEST(Portable, EveryBackendGivesTheGenericBodies) {
  const std::vector<sage::BodyPose>& generic = run_tracker("generic", /*ik=*/false);
  for (en::Backend b : en::available_backends()) {
    if (b == en::Backend::Generic) continue;
    // bf16 products (and 7-bit weights) move joints by millimetres; float32 ones by rounding only.
    const double limit = b == en::Backend::Avx512Bf16 || b == en::Backend::Avx512Q7 ? 0.03 : 1e-4;
    EXPECT_LT(largest_position_difference(run_tracker(en::backend_name(b), false), generic), limit)
        << en::backend_name(b);
  }
}

TEST(Portable, CApiGivesTheCppTrackersBodies) {
  sage_options options;
  sage_options_default(&options);
  options.backend = SAGE_BACKEND_GENERIC;
  options.threads = 1;
  sage_tracker* tracker = nullptr;
  ASSERT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_OK) << sage_last_error();
  // Another tracker, through the C API: the same bodies, bit for bit.
  const std::vector<sage::BodyPose>& cpp = run_tracker("generic", /*ik=*/true);
  for (int i = 0; i < kFrames; ++i) {
    const auto c = sage::test::c_poses(poses_at(i));
    ASSERT_EQ(sage_tracker_push(tracker, i / 60.0, &c[0], &c[1], &c[2]), SAGE_OK);
    sage_body body;
    ASSERT_EQ(sage_tracker_get_body(tracker, &body), SAGE_OK);
    for (int j = 0; j < 22; ++j)
      for (int k = 0; k < 3; ++k) EXPECT_EQ(body.joint_positions[j][k], cpp[size_t(i)].joint_positions[j][k]);
  }
  sage_tracker_destroy(tracker);
  // A backend this CPU cannot run, or none at all, is the caller's error.
  options.backend = 9;
  EXPECT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_ERROR_INVALID_ARGUMENT);
}

// Across platforms: SAGE_PORTABLE_WRITE writes this platform's bodies, SAGE_PORTABLE_COMPARE
// compares with a file another platform wrote (scripts/arm64.sh: x86 writes, arm64 compares).
TEST(Portable, BodiesMatchAnotherPlatformsRun) {
  const char* write = std::getenv("SAGE_PORTABLE_WRITE");
  const char* compare = std::getenv("SAGE_PORTABLE_COMPARE");
  if (!write && !compare) GTEST_SKIP() << "no other platform's run to compare with";
  const std::vector<sage::BodyPose>& bodies = run_tracker("generic", /*ik=*/true);
  if (write) {
    std::ofstream out(write);
    out.precision(9);
    for (const auto& b : bodies)
      for (const auto& joint : b.joint_positions)
        for (float v : joint) out << v << "\n";
    ASSERT_TRUE(out.good()) << write;
  }
  if (compare) {
    std::ifstream in(compare);
    ASSERT_TRUE(in.good()) << compare;
    double worst = 0;
    size_t count = 0;
    for (const auto& b : bodies)
      for (const auto& joint : b.joint_positions)
        for (float v : joint) {
          double other = NAN;
          in >> other;
          worst = std::max(worst, std::fabs(double(v) - other));
          ++count;
        }
    EXPECT_TRUE(in.good()) << compare << " has fewer than " << count << " values";
    // Another compiler's contraction of products into FMAs: rounding, not a different body.
    EXPECT_LT(worst, 1e-3) << "metres, over " << count << " coordinates";
  }
}

}  // namespace
