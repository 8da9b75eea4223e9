// A push at real-time priority (TrackerOptions::realtime_priority, engine/thread_priority.h): the
// pushing thread is SCHED_FIFO while the network runs and has its own policy back after it;
// threads the caller made real-time keep theirs. Raising needs privileges (root, CAP_SYS_NICE or
// RLIMIT_RTPRIO); without them these tests skip, saying so. All but the tracker's run on the
// test's own thread.
#include <gtest/gtest.h>
#include <pthread.h>
#include <sched.h>

#include <atomic>
#include <cmath>
#include <string>
#include <thread>

#include "portable_fixtures.h"
#include "engine/thread_priority.h"
#include "sage/sage.h"
#include "sage/tracker.h"
#include "standing_poses.h"

namespace {

using sage::test::kShippedModel;

struct Policy {
  int policy = -1;
  int priority = -1;
};

Policy policy_of(pthread_t thread) {
  Policy p;
  sched_param param{};
  if (pthread_getschedparam(thread, &p.policy, &param) == 0) p.priority = param.sched_priority;
  return p;
}

// Whether this process may run a thread at SCHED_FIFO 1 (probed on the calling thread, which
// gets its own policy back at once). On the calling thread because qemu-user, which runs these
// tests for arm64, cannot start threads here.
bool may_raise() {
  const Policy own = policy_of(pthread_self());
  sched_param param{};
  param.sched_priority = 1;
  if (pthread_setschedparam(pthread_self(), SCHED_FIFO, &param) != 0) return false;
  param.sched_priority = own.priority;
  pthread_setschedparam(pthread_self(), own.policy, &param);
  return true;
}

#define SKIP_WITHOUT_PRIVILEGES() \
  if (!may_raise())               \
  GTEST_SKIP() << "this process may not use SCHED_FIFO (needs root, CAP_SYS_NICE or ulimit -r)"

using sage::test::standing_poses;

TEST(ThreadPriority, RaisesForItsLifetimeAndRestoresTheThreadsPolicy) {
  SKIP_WITHOUT_PRIVILEGES();
  const Policy before = policy_of(pthread_self());
  ASSERT_EQ(before.policy, SCHED_OTHER);
  {
    sage::engine::ScopedRealtimePriority raised(7);
    EXPECT_TRUE(raised.raised());
    const Policy during = policy_of(pthread_self());
    EXPECT_EQ(during.policy, SCHED_FIFO);
    EXPECT_EQ(during.priority, 7);
  }
  const Policy after = policy_of(pthread_self());
  EXPECT_EQ(after.policy, before.policy);
  EXPECT_EQ(after.priority, before.priority);
}

TEST(ThreadPriority, ZeroAndHigherRealtimeThreadsChangeNothing) {
  {
    sage::engine::ScopedRealtimePriority off(0);
    EXPECT_FALSE(off.raised());
    EXPECT_EQ(policy_of(pthread_self()).policy, SCHED_OTHER);
  }
  SKIP_WITHOUT_PRIVILEGES();
  sched_param param{};
  param.sched_priority = 20;  // the caller's real-time thread, above the tracker's default
  ASSERT_EQ(pthread_setschedparam(pthread_self(), SCHED_RR, &param), 0);
  {
    sage::engine::ScopedRealtimePriority lower(1);
    EXPECT_FALSE(lower.raised());
    const Policy during = policy_of(pthread_self());
    EXPECT_EQ(during.policy, SCHED_RR);
    EXPECT_EQ(during.priority, 20);
  }
  {
    sage::engine::ScopedRealtimePriority higher(30);  // raised, then back to RR 20
    EXPECT_TRUE(higher.raised());
    EXPECT_EQ(policy_of(pthread_self()).priority, 30);
  }
  const Policy after = policy_of(pthread_self());
  EXPECT_EQ(after.policy, SCHED_RR);
  EXPECT_EQ(after.priority, 20);
  param.sched_priority = 0;  // the tests after this one run at the default policy
  pthread_setschedparam(pthread_self(), SCHED_OTHER, &param);
}

// The tracker's default raises its pushes: a second thread watching the pushing thread sees it
// at SCHED_FIFO 1 during pushes, and at its own policy once pushing ends; the bodies equal those
// of a tracker with realtime_priority 0. (Not run under qemu-user: scripts/arm64.sh.)
TEST(ThreadPriority, TrackerPushesRunAtFifoAndGiveTheSameBodies) {
  SKIP_WITHOUT_PRIVILEGES();
  ASSERT_EQ(sage::TrackerOptions{}.realtime_priority, 1);
  sage::BodyPose raised_body, plain_body;
  std::atomic<bool> pushing{true};
  std::atomic<int> fifo_seen{0};
  std::thread pusher([&] {
    sage::Tracker tracker(kShippedModel);
    for (int i = 0; i < 400 && (i < 21 || fifo_seen.load() == 0); ++i) {
      const auto p = standing_poses(i);
      tracker.push(i / 60.0, p[0], p[1], p[2]);
    }
    pushing = false;
    EXPECT_EQ(policy_of(pthread_self()).policy, SCHED_OTHER);
    tracker.reset();
    for (int i = 0; i < 22; ++i) {
      const auto p = standing_poses(i);
      tracker.push(i / 60.0, p[0], p[1], p[2]);
    }
    tracker.latest(raised_body);
  });
  const pthread_t watched = pusher.native_handle();
  while (pushing.load()) {
    const Policy p = policy_of(watched);
    if (p.policy == SCHED_FIFO && p.priority == 1) fifo_seen.fetch_add(1);
    std::this_thread::yield();
  }
  pusher.join();
  EXPECT_GT(fifo_seen.load(), 0) << "the pushing thread was never seen at SCHED_FIFO 1";

  sage::TrackerOptions options;
  options.realtime_priority = 0;
  sage::Tracker plain(kShippedModel, options);
  for (int i = 0; i < 22; ++i) {
    const auto p = standing_poses(i);
    plain.push(i / 60.0, p[0], p[1], p[2]);
  }
  ASSERT_TRUE(plain.latest(plain_body));
  EXPECT_EQ(raised_body.frame_index, plain_body.frame_index);
  for (int j = 0; j < 22; ++j)
    for (int k = 0; k < 3; ++k)
      EXPECT_EQ(raised_body.joint_positions[j][k], plain_body.joint_positions[j][k]) << j;
}

TEST(ThreadPriority, OptionsOutOfRangeAreRefusedByName) {
  for (int bad : {-1, 100}) {
    sage::TrackerOptions options;
    options.realtime_priority = bad;
    try {
      sage::Tracker tracker(kShippedModel, options);
      ADD_FAILURE() << "realtime_priority " << bad << " accepted";
    } catch (const std::exception& e) {
      EXPECT_NE(std::string(e.what()).find("realtime_priority"), std::string::npos) << e.what();
    }
  }
  sage_options options;
  sage_options_default(&options);
  EXPECT_EQ(options.realtime_priority, 1);
  options.realtime_priority = 100;
  sage_tracker* tracker = nullptr;
  EXPECT_EQ(sage_tracker_create(kShippedModel.c_str(), &options, &tracker), SAGE_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(tracker, nullptr);
  EXPECT_NE(std::string(sage_last_error()).find("realtime_priority"), std::string::npos);
}

}  // namespace
