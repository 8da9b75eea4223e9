#include "engine/thread_priority.h"

#include <atomic>

#if defined(__unix__) || defined(__APPLE__)
#include <pthread.h>
#include <sched.h>
#define SAGE_HAS_POSIX_PRIORITY 1
#endif

namespace sage::engine {

namespace {
// Set once the system has refused: the process's privileges do not change under a tracker.
std::atomic<bool> refused{false};
thread_local int current_priority = 0;
}  // namespace

int this_thread_realtime_priority() { return current_priority; }

ScopedRealtimePriority::ScopedRealtimePriority(int priority) : outer_(current_priority) {
#ifdef SAGE_HAS_POSIX_PRIORITY
  if (priority <= 0 || refused.load(std::memory_order_relaxed)) return;
  sched_param own{};
  if (pthread_getschedparam(pthread_self(), &policy_, &own) != 0) return;
  priority_ = own.sched_priority;
  if ((policy_ == SCHED_FIFO || policy_ == SCHED_RR) && priority_ >= priority) {
    current_priority = priority_;
    return;
  }
  sched_param raised{};
  raised.sched_priority = priority;
  if (pthread_setschedparam(pthread_self(), SCHED_FIFO, &raised) == 0) {
    raised_ = true;
    current_priority = priority;
  } else {
    refused.store(true, std::memory_order_relaxed);
  }
#else
  (void)priority;
#endif
}

ScopedRealtimePriority::~ScopedRealtimePriority() {
  current_priority = outer_;
#ifdef SAGE_HAS_POSIX_PRIORITY
  if (!raised_) return;
  sched_param own{};
  own.sched_priority = priority_;
  pthread_setschedparam(pthread_self(), policy_, &own);
#endif
}

}  // namespace sage::engine
