// The engine's worker pool (engine/worker_pool.h): every chunk runs exactly once whether helpers
// are quick, held off (as a preempted helper is) or stuck inside a chunk, and the backends'
// multi-threaded products and DiT stacks give the 1-thread bodies bit for bit. Here rather than
// in tests/portable: qemu-user, which runs those for arm64, cannot start threads.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <string>
#include <thread>
#include <vector>

#include "engine/backend.h"
#include "engine/networks.h"
#include "engine/ops.h"
#include "random_dit.h"
#include "engine/worker_pool.h"

namespace en = sage::engine;

namespace {

using sage::test::normal;

// How often each chunk ran, and whether every worker number was one of the threads.
struct Tally {
  explicit Tally(int64_t chunks) : runs(size_t(chunks)) {}
  std::vector<std::atomic<int>> runs;
  std::atomic<int> caller{0}, helpers{0}, bad_worker{0};
  void record(int64_t chunk, int worker, int threads) {
    runs[size_t(chunk)].fetch_add(1);
    (worker == 0 ? caller : helpers).fetch_add(1);
    if (worker < 0 || worker >= std::max(threads, 1)) bad_worker.fetch_add(1);
  }
  bool each_once() const {
    return std::all_of(runs.begin(), runs.end(), [](const std::atomic<int>& r) { return r.load() == 1; });
  }
};

TEST(WorkerPool, EveryChunkRunsOnceForAnyThreadCount) {
  en::WorkerPool pool;
  for (int threads : {0, 1, 2, 3, 4})
    for (int64_t chunks : {0, 1, 2, 7, 1000})
      for (int repeat = 0; repeat < 20; ++repeat) {
        SCOPED_TRACE(std::to_string(threads) + " threads, " + std::to_string(chunks) + " chunks");
        Tally tally(chunks);
        pool.parallel_for(chunks, threads, [&](int64_t c, int w) { tally.record(c, w, threads); });
        ASSERT_TRUE(tally.each_once());
        ASSERT_EQ(tally.bad_worker.load(), 0);
        if (threads <= 1) {
          ASSERT_EQ(tally.helpers.load(), 0);
        }
      }
}

TEST(WorkerPool, CallerFinishesAloneWhileHelpersAreHeld) {
  en::WorkerPool pool;
  pool.parallel_for(8, 3, [](int64_t, int) {});  // the helpers exist and wait
  pool.hold_helpers(true);
  for (int repeat = 0; repeat < 50; ++repeat) {
    Tally tally(64);
    pool.parallel_for(64, 3, [&](int64_t c, int w) { tally.record(c, w, 3); });
    ASSERT_TRUE(tally.each_once());
    ASSERT_EQ(tally.helpers.load(), 0);
  }
  // Released, helpers that skipped those jobs claim nothing of them late.
  pool.hold_helpers(false);
  for (int repeat = 0; repeat < 50; ++repeat) {
    Tally tally(64);
    pool.parallel_for(64, 3, [&](int64_t c, int w) { tally.record(c, w, 3); });
    ASSERT_TRUE(tally.each_once());
  }
}

TEST(WorkerPool, CallerTakesEveryChunkAHelperHasNotStarted) {
  // A helper stuck inside its chunk until every other chunk is done: the caller must run all
  // of those itself (it would deadlock if it waited for the helper first).
  en::WorkerPool pool;
  constexpr int64_t kChunks = 200;
  Tally tally(kChunks);
  std::atomic<int64_t> finished{0};
  std::atomic<bool> helper_started{false};
  pool.parallel_for(kChunks, 2, [&](int64_t c, int w) {
    if (w != 0 && !helper_started.exchange(true)) {
      while (finished.load() < kChunks - 1) std::this_thread::yield();
    } else if (w == 0) {
      // Give the helper time to claim one chunk; the test holds without it, only less strictly.
      const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(10);
      while (!helper_started.load() && std::chrono::steady_clock::now() < until) std::this_thread::yield();
    }
    tally.record(c, w, 2);
    finished.fetch_add(1);
  });
  EXPECT_TRUE(tally.each_once());
  EXPECT_TRUE(helper_started.load());
  EXPECT_EQ(tally.helpers.load(), 1);
  EXPECT_EQ(tally.caller.load(), kChunks - 1);
}

TEST(WorkerPool, ConcurrentCallersEachGetEveryChunk) {
  en::WorkerPool pool;
  std::atomic<int> failures{0};
  auto caller = [&] {
    for (int repeat = 0; repeat < 200; ++repeat) {
      Tally tally(37);
      pool.parallel_for(37, 2, [&](int64_t c, int w) { tally.record(c, w, 2); });
      if (!tally.each_once() || tally.bad_worker.load() != 0) failures.fetch_add(1);
    }
  };
  std::thread other(caller);
  caller();
  other.join();
  EXPECT_EQ(failures.load(), 0);
}

TEST(WorkerPool, ABodysOwnParallelForRunsOnItsThread) {
  en::WorkerPool pool;
  Tally outer(16), inner(16 * 5);
  pool.parallel_for(16, 2, [&](int64_t c, int w) {
    outer.record(c, w, 2);
    const auto self = std::this_thread::get_id();
    pool.parallel_for(5, 2, [&](int64_t i, int iw) {
      inner.record(c * 5 + i, iw, 1);
      EXPECT_EQ(std::this_thread::get_id(), self);
    });
  });
  EXPECT_TRUE(outer.each_once());
  EXPECT_TRUE(inner.each_once());
  EXPECT_EQ(inner.bad_worker.load(), 0);
}

class ThreadedBackend : public ::testing::TestWithParam<en::Backend> {
 protected:
  void SetUp() override {
    const en::BackendTable& t = en::backend_table(GetParam());
    if (!t.available()) GTEST_SKIP() << t.name << ": this build or CPU lacks " << t.needs;
  }
  void TearDown() override { en::worker_pool().hold_helpers(false); }
};

TEST_P(ThreadedBackend, LinearEqualsOneThread) {
  // Large enough that every backend shares it between threads; several panels of each.
  const int64_t out = 101, in = 67, rows = 13;
  const std::vector<float> w = normal(size_t(out * in), 1), b = normal(size_t(out), 2);
  const en::Linear linear(w.data(), b.data(), out, in, GetParam());
  const std::vector<float> x = normal(size_t(rows * in), 3);
  for (bool accumulate : {false, true}) {
    std::vector<float> want = normal(size_t(rows * out), 4);
    linear.apply(x.data(), rows, want.data(), accumulate, 1);
    for (bool held : {false, true})
      for (int threads : {2, 3}) {
        en::worker_pool().hold_helpers(held);
        std::vector<float> got = normal(size_t(rows * out), 4);
        linear.apply(x.data(), rows, got.data(), accumulate, threads);
        EXPECT_EQ(got, want) << threads << " threads" << (held ? ", helpers held" : "")
                             << (accumulate ? ", accumulate" : "");
      }
  }
}

TEST_P(ThreadedBackend, DitStackEqualsOneThread) {
  // Several panels per product and more (window, head) pairs than threads.
  const en::DitShape shape{64, 2, 128};
  const int64_t W = shape.width, layers = 2, steps = 2, batch = 3, tokens = 5;
  std::vector<std::vector<float>> storage;
  const auto blocks = sage::test::random_dit_blocks(shape, layers, steps, storage);
  uint32_t seed = 1000;  // the inputs' draws, after the weights'
  const en::DitStack stack(shape, blocks, GetParam());
  for (size_t step = 0; step < size_t(steps); ++step) {
    const std::vector<float> x = normal(size_t(batch * tokens * W), seed++);
    std::vector<float> want = x;
    stack.run(want.data(), batch, tokens, step, 1);
    for (bool held : {false, true})
      for (int threads : {2, 3}) {
        en::worker_pool().hold_helpers(held);
        std::vector<float> got = x;
        stack.run(got.data(), batch, tokens, step, threads);
        EXPECT_EQ(got, want) << "step " << step << ", " << threads << " threads"
                             << (held ? ", helpers held" : "");
      }
  }
}

INSTANTIATE_TEST_SUITE_P(Backends, ThreadedBackend, ::testing::ValuesIn(en::registered_backends()),
                         [](const ::testing::TestParamInfo<en::Backend>& info) {
                           std::string name = en::backend_name(info.param);
                           std::replace(name.begin(), name.end(), '-', '_');
                           return name;
                         });

}  // namespace
