#pragma once
// The engine's parallel loops: a phase is split into independent chunks that the calling thread
// and a few persistent helper threads claim one at a time from one atomic counter. The caller
// claims chunks too, so a helper that the scheduler has preempted (a busy neighbour on its core)
// never holds the phase up: the caller takes every chunk no helper has started, and waits only
// for chunks a helper is running. An OpenMP team instead waits at every barrier for each member.
// Helpers spin briefly between phases, then sleep on a condition variable. They run a job at the
// caller's real-time priority (this_thread_realtime_priority(), thread_priority.h), so that a
// push raised above a busy game's threads has its helpers raised too.
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

namespace sage::engine {

class WorkerPool {
 public:
  // A pool that starts helpers as parallel_for first needs them.
  WorkerPool();
  ~WorkerPool();  // stops and joins the helpers; no parallel_for may be running
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  // Runs body(chunk, worker) exactly once for every chunk in [0, chunks), on the calling thread
  // and up to threads - 1 helpers; worker (0 for the caller, < threads) tells apart those that
  // run at the same time (scratch space per worker). Returns when every chunk has finished. With
  // threads <= 1 or one chunk, the caller runs them in order and starts nothing. A second caller
  // while the pool is busy (another thread, or a body) runs all its chunks itself.
  template <class Body>
  void parallel_for(int64_t chunks, int threads, Body&& body) {
    if (threads <= 1 || chunks <= 1) {
      for (int64_t c = 0; c < chunks; ++c) body(c, 0);
      return;
    }
    run(
        chunks, threads, [](void* b, int64_t c, int w) { (*static_cast<Body*>(b))(c, w); }, &body);
  }

  // While held, helpers claim no chunk (they wait as a preempted helper would): for tests of
  // the caller finishing a phase alone.
  void hold_helpers(bool held) { held_.store(held); }

 private:
  using Invoke = void (*)(void* body, int64_t chunk, int worker);
  void run(int64_t chunks, int threads, Invoke invoke, void* body);
  void helper(int index);
  // Claims chunks of the job of generation `generation` until none is left or a newer job began.
  void claim(uint32_t generation, int worker);

  // One parallel_for at a time; a flag, not a mutex, so that a body's own parallel_for (on the
  // caller or a helper) just runs its chunks on that thread.
  std::atomic<bool> busy_{false};
  // (generation << 32) | next chunk to claim: a helper claims with one compare-and-swap, which
  // fails once the job it read has been replaced, so it never runs a chunk of a finished job.
  std::atomic<uint64_t> state_{0};
  // The current job, written before its generation is published and unchanged until it ends.
  std::atomic<Invoke> invoke_{nullptr};
  std::atomic<void*> body_{nullptr};
  std::atomic<int64_t> chunks_{0};
  std::atomic<int> helpers_wanted_{0};  // helpers 0 .. helpers_wanted_ - 1 join this job
  std::atomic<int> priority_{0};        // the caller's SCHED_FIFO priority, 0: none
  std::atomic<int64_t> done_{0};        // chunks of the current job finished
  std::atomic<bool> held_{false};
  std::atomic<bool> stop_{false};

  std::mutex sleep_;
  std::condition_variable wake_;
  std::atomic<int> sleepers_{0};
  std::vector<std::thread> threads_;
};

// The pool every backend's parallel loops share.
WorkerPool& worker_pool();

// [begin, end) of n items for part `part` of `parts`.
inline std::pair<int64_t, int64_t> share(int64_t n, int64_t part, int64_t parts) {
  return {n * part / parts, n * (part + 1) / parts};
}

}  // namespace sage::engine
