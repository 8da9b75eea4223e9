// The C API's binary interface: the version numbers the header and the library give, the struct
// sizes a binding checks its mirrors with, and sage_options' size field: a caller built against
// an older, shorter sage_options gets the defaults for the fields it does not know, and a size
// the struct never had is refused.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "portable_fixtures.h"
#include "sage/sage.h"
#include "standing_poses.h"
#include "test_util.h"

namespace {

using sage::test::kShippedModel;

// sage_options as a caller built against the header before use_foot_lock declares it: the
// header's fields through use_smoothing.
struct OptionsThroughSmoothing {
  uint32_t size;
  int32_t threads;
  const char* device;
  int32_t world;
  int32_t diffusion_steps;
  int32_t use_refiner;
  float init_noise_sigma;
  uint64_t seed;
  float max_gap_seconds;
  const char* skeleton_path;
  int32_t backend;
  int32_t use_ik;
  const char* body_path;
  int32_t realtime_priority;
  int32_t use_smoothing;
};

// The oldest: the fields through skeleton_path.
struct OptionsThroughSkeleton {
  uint32_t size;
  int32_t threads;
  const char* device;
  int32_t world;
  int32_t diffusion_steps;
  int32_t use_refiner;
  float init_noise_sigma;
  uint64_t seed;
  float max_gap_seconds;
  const char* skeleton_path;
};

#if UINTPTR_MAX == UINT64_MAX
static_assert(sizeof(OptionsThroughSmoothing) == 80 && sizeof(OptionsThroughSkeleton) == 56);
const char* const kSizes = "56, 64, 72, 80 or 88";
#endif

// The joint positions of 3 pushes of someone standing, through a tracker created with the
// options at `options` (NULL: the defaults). The poses are 0.6 m low, the feet predicted under
// the floor: the foot lock shows.
std::vector<float> standing_bodies(const void* options) {
  sage_tracker* tracker = nullptr;
  EXPECT_EQ(sage_tracker_create(kShippedModel.c_str(), static_cast<const sage_options*>(options), &tracker),
            SAGE_OK)
      << sage_last_error();
  std::vector<float> positions;
  if (!tracker) return positions;
  for (int i = 0; i < 3; ++i) {  // few: a push takes seconds under qemu (scripts/arm64.sh)
    auto standing = sage::test::standing_poses(i);
    for (auto& pose : standing) pose.position[2] -= 0.6f;
    const auto p = sage::test::c_poses(standing);
    sage_tracker_push(tracker, i / 60.0, &p[0], &p[1], &p[2]);
    sage_body body;
    if (sage_tracker_get_body(tracker, &body) == SAGE_OK)
      positions.insert(positions.end(), &body.joint_positions[0][0], &body.joint_positions[0][0] + 22 * 3);
  }
  sage_tracker_destroy(tracker);
  return positions;
}

TEST(CApiAbi, TheHeadersVersionsAreTheLibrarys) {
  EXPECT_EQ(sage_abi_version(), SAGE_ABI_VERSION);
  EXPECT_EQ(sage_version(), std::to_string(SAGE_VERSION_MAJOR) + "." + std::to_string(SAGE_VERSION_MINOR) +
                                "." + std::to_string(SAGE_VERSION_PATCH));
}

TEST(CApiAbi, StructSizesAreTheHeaders) {
  EXPECT_EQ(sage_struct_size(SAGE_STRUCT_POSE), sizeof(sage_pose));
  EXPECT_EQ(sage_struct_size(SAGE_STRUCT_BODY), sizeof(sage_body));
  EXPECT_EQ(sage_struct_size(SAGE_STRUCT_OPTIONS), sizeof(sage_options));
  EXPECT_EQ(sage_struct_size(3), 0u);
  EXPECT_EQ(sage_struct_size(-1), 0u);
}

TEST(CApiAbi, DefaultsFillOnlyTheCallersSize) {
  sage_options options;
  sage_options_default(&options);
  EXPECT_EQ(options.size, sizeof(sage_options));
  EXPECT_EQ(options.use_foot_lock, 1);

  // The bytes past an older caller's struct are not its own: left as they were.
  unsigned char buffer[sizeof(sage_options)];
  std::memset(buffer, 0xA5, sizeof buffer);
  ASSERT_EQ(sage_options_init(reinterpret_cast<sage_options*>(buffer), sizeof(OptionsThroughSmoothing)),
            SAGE_OK);
  OptionsThroughSmoothing old;
  std::memcpy(&old, buffer, sizeof old);
  EXPECT_EQ(old.size, sizeof old);
  EXPECT_STREQ(old.device, "cpu");
  EXPECT_EQ(old.threads, 1);
  EXPECT_EQ(old.use_refiner, -1);
  EXPECT_EQ(old.max_gap_seconds, 0.5f);
  EXPECT_EQ(old.use_ik, 1);
  EXPECT_EQ(old.realtime_priority, 1);
  EXPECT_EQ(old.use_smoothing, 1);
  for (size_t i = sizeof old; i < sizeof buffer; ++i) EXPECT_EQ(buffer[i], 0xA5) << "byte " << i;
}

// The tail of a buffer past the caller's struct holds what would change the bodies (zeros: foot
// lock off) or fail creation (0xFF: backend -1) if the library read it.
TEST(CApiAbi, AnOlderCallerGetsTheDefaultsForTheFieldsItDoesNotKnow) {
  const std::vector<float> defaults = standing_bodies(nullptr);
  ASSERT_FALSE(defaults.empty());
  sage_options no_foot_lock;
  sage_options_default(&no_foot_lock);
  no_foot_lock.use_foot_lock = 0;
  ASSERT_NE(standing_bodies(&no_foot_lock), defaults) << "the foot lock does not show: nothing to test";

  unsigned char zeros[sizeof(sage_options)] = {};
  OptionsThroughSmoothing through_smoothing;
  ASSERT_EQ(sage_options_init(reinterpret_cast<sage_options*>(&through_smoothing), sizeof through_smoothing),
            SAGE_OK);
  std::memcpy(zeros, &through_smoothing, sizeof through_smoothing);
  EXPECT_EQ(standing_bodies(zeros), defaults);

  unsigned char ones[sizeof(sage_options)];
  std::memset(ones, 0xFF, sizeof ones);
  OptionsThroughSkeleton through_skeleton;
  ASSERT_EQ(sage_options_init(reinterpret_cast<sage_options*>(&through_skeleton), sizeof through_skeleton),
            SAGE_OK);
  std::memcpy(ones, &through_skeleton, sizeof through_skeleton);
  EXPECT_EQ(standing_bodies(ones), defaults);
}

#if UINTPTR_MAX == UINT64_MAX
TEST(CApiAbi, ASizeTheStructNeverHadIsRefused) {
  // Below the oldest, between two layouts, beyond this header's, and a struct never defaulted.
  for (uint32_t size : {0u, 4u, 55u, 60u, 84u, 96u, 4096u, UINT32_MAX}) {
    unsigned char buffer[128];
    std::memset(buffer, 0xA5, sizeof buffer);
    EXPECT_EQ(sage_options_init(reinterpret_cast<sage_options*>(buffer), size), SAGE_ERROR_INVALID_ARGUMENT);
    EXPECT_STREQ(sage_last_error(),
                 ("sage_options_init: size " + std::to_string(size) + ": expected " + kSizes +
                  " (sizeof(sage_options) in the caller's sage.h; sage_options_default "
                  "sets it)")
                     .c_str());
    for (unsigned char byte : buffer) EXPECT_EQ(byte, 0xA5);

    sage_options options;
    sage_options_default(&options);
    options.size = size;
    sage_tracker* tracker = nullptr;
    EXPECT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_ERROR_INVALID_ARGUMENT);
    EXPECT_EQ(tracker, nullptr);
    EXPECT_STREQ(sage_last_error(), ("options.size " + std::to_string(size) + ": expected " + kSizes +
                                     " (sizeof(sage_options) in the caller's sage.h; sage_options_default "
                                     "sets it)")
                                        .c_str());
  }
  EXPECT_EQ(sage_options_init(nullptr, sizeof(sage_options)), SAGE_ERROR_INVALID_ARGUMENT);
  EXPECT_STREQ(sage_last_error(), "options is NULL");
}
#endif

}  // namespace
