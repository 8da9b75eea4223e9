#include "engine/worker_pool.h"

#include <chrono>

#include "engine/thread_priority.h"

#if defined(__unix__) || defined(__APPLE__)
#include <pthread.h>
#include <sched.h>
#define SAGE_HAS_POSIX_PRIORITY 1
#endif

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define SAGE_SPIN_PAUSE() _mm_pause()
#elif defined(__aarch64__)
#define SAGE_SPIN_PAUSE() asm volatile("yield")
#else
#define SAGE_SPIN_PAUSE() ((void)0)
#endif

namespace sage::engine {
namespace {

// A state whose chunk index is kClosed offers nothing to claim: the job before it has ended.
constexpr uint64_t kClosed = 0xffffffffu;
// How long an idle helper spins before it sleeps: longer than the gap between two phases of a
// push (a few microseconds), far shorter than the gap between pushes at headset rate.
constexpr auto kSpin = std::chrono::microseconds(200);

uint32_t generation_of(uint64_t state) { return uint32_t(state >> 32); }
uint64_t index_of(uint64_t state) { return state & kClosed; }

// The calling helper at SCHED_FIFO `priority`, or its default policy for 0; a refusal leaves it.
void run_at(int priority) {
#ifdef SAGE_HAS_POSIX_PRIORITY
  sched_param param{};
  param.sched_priority = priority;
  pthread_setschedparam(pthread_self(), priority > 0 ? SCHED_FIFO : SCHED_OTHER, &param);
#else
  (void)priority;
#endif
}

}  // namespace

WorkerPool::WorkerPool() = default;

WorkerPool::~WorkerPool() {
  {
    std::lock_guard<std::mutex> lock(sleep_);
    stop_.store(true);
  }
  wake_.notify_all();
  for (auto& t : threads_) t.join();
}

void WorkerPool::run(int64_t chunks, int threads, Invoke invoke, void* body) {
  if (busy_.exchange(true, std::memory_order_acquire)) {
    for (int64_t c = 0; c < chunks; ++c) invoke(body, c, 0);
    return;
  }
  const int helpers = threads - 1;
  while (int(threads_.size()) < helpers) {
    const int index = int(threads_.size());
    threads_.emplace_back([this, index] { helper(index); });
  }
  // The job is written before its generation is published (an open state); helpers read it
  // only after they have seen that state.
  const uint32_t generation = generation_of(state_.load()) + 1;
  invoke_.store(invoke, std::memory_order_relaxed);
  body_.store(body, std::memory_order_relaxed);
  chunks_.store(chunks, std::memory_order_relaxed);
  helpers_wanted_.store(helpers, std::memory_order_relaxed);
  priority_.store(this_thread_realtime_priority(), std::memory_order_relaxed);
  done_.store(0, std::memory_order_relaxed);
  state_.store(uint64_t(generation) << 32);
  if (sleepers_.load() > 0) {
    { std::lock_guard<std::mutex> lock(sleep_); }
    wake_.notify_all();
  }
  claim(generation, 0);
  // Every chunk is claimed: wait for those helpers are still running, never for a helper that
  // has not started one.
  // A helper preempted inside its chunk needs this core more than the spinning caller does.
  for (int spins = 0; done_.load(std::memory_order_acquire) < chunks; ++spins) {
    SAGE_SPIN_PAUSE();
    if (spins >= 4096) std::this_thread::yield();
  }
  // Close the job before the next one's fields are written, so that a helper which read this
  // job's state late cannot claim from a mix of the two.
  state_.store((uint64_t(generation + 1) << 32) | kClosed);
  busy_.store(false, std::memory_order_release);
}

void WorkerPool::claim(uint32_t generation, int worker) {
  uint64_t state = state_.load(std::memory_order_acquire);
  if (generation_of(state) != generation) return;
  const Invoke invoke = invoke_.load(std::memory_order_relaxed);
  void* const body = body_.load(std::memory_order_relaxed);
  const int64_t chunks = chunks_.load(std::memory_order_relaxed);
  // A successful compare-and-swap on this generation means the job is still open, so the fields
  // read above are its own.
  while (generation_of(state) == generation && int64_t(index_of(state)) < chunks) {
    if (state_.compare_exchange_weak(state, state + 1, std::memory_order_acq_rel,
                                     std::memory_order_acquire)) {
      invoke(body, int64_t(index_of(state)), worker);
      done_.fetch_add(1, std::memory_order_release);
      state = state_.load(std::memory_order_acquire);
    }
  }
}

void WorkerPool::helper(int index) {
  uint32_t seen = 0;
  int priority = -1;  // unknown: inherited from whichever thread started the helper
  const auto offered = [&](uint64_t state) {
    return index_of(state) != kClosed && generation_of(state) != seen;
  };
  while (!stop_.load(std::memory_order_relaxed)) {
    uint64_t state = state_.load(std::memory_order_acquire);
    if (offered(state)) {
      seen = generation_of(state);
      if (index < helpers_wanted_.load(std::memory_order_relaxed) && !held_.load(std::memory_order_relaxed)) {
        // A system call only when the caller's priority changes (a stale read of the next job's
        // is harmless: claim checks the generation).
        const int wanted = priority_.load(std::memory_order_relaxed);
        if (wanted != priority) run_at(priority = wanted);
        claim(seen, index + 1);
      }
      continue;
    }
    const auto until = std::chrono::steady_clock::now() + kSpin;
    for (int spins = 0; !offered(state_.load(std::memory_order_relaxed)); ++spins) {
      SAGE_SPIN_PAUSE();
      if (spins % 64 != 63) continue;
      // A real-time caller waiting on this core gets it back (FIFO has no time slices).
      std::this_thread::yield();
      if (std::chrono::steady_clock::now() > until) {
        // The caller publishes its state, then looks for sleepers; a helper counts itself a
        // sleeper, then looks at the state: one of the two sees the other.
        std::unique_lock<std::mutex> lock(sleep_);
        sleepers_.fetch_add(1);
        wake_.wait(lock, [&] { return stop_.load() || offered(state_.load()); });
        sleepers_.fetch_sub(1);
        break;
      }
    }
  }
}

WorkerPool& worker_pool() {
  static WorkerPool pool;
  return pool;
}

}  // namespace sage::engine
