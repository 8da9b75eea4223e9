// A push allocates nothing once the tracker is warm: a game's frame must not wait on the heap.
// This binary replaces the global operator new to count the allocations of the calling thread
// while a push runs.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <new>
#include <string>

#include "portable_fixtures.h"
#include "sage/tracker.h"
#include "standing_poses.h"

namespace {

thread_local bool counting = false;
thread_local long allocations = 0;

}  // namespace

void* operator new(std::size_t size) {
  if (counting) ++allocations;
  if (void* p = std::malloc(size ? size : 1)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t size) { return operator new(size); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }

namespace {

using sage::test::kShippedModel;

using sage::test::standing_poses;

TEST(Allocations, AWarmPushAllocatesNothing) {
  for (bool ik : {true, false}) {
    sage::TrackerOptions options;
    options.threads = 1;
    options.ik = ik;
    sage::Tracker tracker(kShippedModel, options);
    sage::BodyPose body;
    long during_warm = 0;
    for (int i = 0; i < 23; ++i) {
      const auto p = standing_poses(i);
      allocations = 0;
      counting = i >= 21;  // past the 20-frame window and its first full push
      ASSERT_EQ(tracker.push(i / 60.0, p[0], p[1], p[2]), sage::PushResult::Accepted);
      ASSERT_TRUE(tracker.latest(body));
      counting = false;
      during_warm += i >= 21 ? allocations : 0;
    }
    EXPECT_EQ(during_warm, 0) << "ik " << ik;
  }
}

}  // namespace
