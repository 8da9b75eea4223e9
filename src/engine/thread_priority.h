#pragma once
// A push at real-time priority. On a busy machine a push the scheduler preempts waits for a
// whole time slice (4 ms at a 250 Hz tick), longer than the push itself; a thread at SCHED_FIFO
// runs until it is done (README "Performance", docs/streaming.md "Threads").

namespace sage::engine {

// While it lives, the calling thread runs at SCHED_FIFO `priority` (1-99), where the process
// may (root, CAP_SYS_NICE, or RLIMIT_RTPRIO >= priority: `ulimit -r`); its own policy and
// priority come back when it ends. A thread already real-time at `priority` or above is left as
// it is; priority 0, a refusal by the system, or a platform without POSIX real-time scheduling
// change nothing. Two system calls when it raises, none once the process has been refused.
class ScopedRealtimePriority {
 public:
  explicit ScopedRealtimePriority(int priority);
  ~ScopedRealtimePriority();
  ScopedRealtimePriority(const ScopedRealtimePriority&) = delete;
  ScopedRealtimePriority& operator=(const ScopedRealtimePriority&) = delete;

  bool raised() const { return raised_; }

 private:
  bool raised_ = false;
  int outer_ = 0;   // this_thread_realtime_priority() before it
  int policy_ = 0;  // the thread's own, restored at the end
  int priority_ = 0;
};

// The SCHED_FIFO priority the innermost live ScopedRealtimePriority of the calling thread raised
// it to or found it at, 0 where none did: the worker pool's helpers run a push's chunks at it.
int this_thread_realtime_priority();

}  // namespace sage::engine
