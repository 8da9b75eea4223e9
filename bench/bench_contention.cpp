// bench_contention: the engine's single-stream latency inside a busy game, for each thread
// count, quiet and with one competing busy thread per core (the game's render, physics, audio),
// measured side by side in one run on identical random weights (README "Performance"). Pushes
// come on a 60 Hz clock (the tracker sleeping between frames, as in a game) and back to back, at
// the tracker's default push priority (SCHED_FIFO 1 with one thread, TrackerOptions::
// realtime_priority; with more threads the pushing thread raised by the caller, the pool's
// helpers following it) and with it off (0: the pushing thread's own policy).
//
//   bench_contention [--presets sage-small,sage] [--frames 300] [--backend auto]
//                    [--threads 1,2] [--nice N] [--realtime-priority 1,0] [--steps N]
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <sstream>
#include <thread>
#include <vector>

#include "engine/backend.h"
#include "engine/model.h"
#include "engine/random.h"
#include "engine/stream.h"
#include "engine/thread_priority.h"
#include "model/engine_bridge.h"
#include "model/sage_model.h"
#include "sage/tracker.h"

namespace {

using Clock = std::chrono::steady_clock;

struct Settings {
  int nice = 0;  // of the tracker's thread (the busy threads stay at 0)
  // SCHED_FIFO priorities of the pushes (Stream::Options::realtime_priority), one row each.
  std::vector<int> priorities{sage::TrackerOptions{}.realtime_priority, 0};
  std::vector<std::string> presets{"sage-small", "sage"};
  std::vector<int> threads{1, 2};
  int frames = 300;
  std::string backend = "auto";
  int steps = 0;  // DDIM steps per frame (0: the preset's)
};

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');) out.push_back(item);
  return out;
}

double percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, size_t(q * double(v.size() - 1) + 0.5))];
}

// Busy threads, one per core, spinning as a game's workers do while `running`.
class Load {
 public:
  explicit Load(bool on) {
    if (!on) return;
    const unsigned cores = std::max(1u, std::thread::hardware_concurrency());
    for (unsigned i = 0; i < cores; ++i)
      workers_.emplace_back([this] {
        volatile double x = 1.0;
        while (running_.load(std::memory_order_relaxed)) x = x * 1.0000001 + 1e-9;
      });
  }
  ~Load() {
    running_ = false;
    for (auto& w : workers_) w.join();
  }

 private:
  std::atomic<bool> running_{true};
  std::vector<std::thread> workers_;
};

// Per-frame milliseconds of one stream over `frames` frames after 30 of warm-up: pushed on a
// 60 Hz clock as a game does (sleeping between frames), or back to back when not `paced`.
std::vector<double> stream_frames(const sage::engine::Model& model, int threads, int frames, bool load,
                                  bool paced, int priority) {
  sage::engine::Stream::Options options;
  options.threads = threads;
  options.realtime_priority = priority;
  // The game's busy threads start before the caller is raised, so they run at the normal policy
  // (a thread inherits its creator's).
  Load competing(load);
  // A stream raises its pushes with one thread only; with more, the caller raises its own thread
  // (as a game's real-time thread would be), and the worker pool's helpers follow it.
  const sage::engine::ScopedRealtimePriority caller(threads > 1 ? priority : 0);
  sage::engine::Stream stream(model, options);
  const auto& c = model.config();
  std::vector<float> input(size_t(c.sparse_dim())), motion(size_t(c.motion_dim()));
  sage::engine::NormalSource noise(5);
  std::vector<double> ms;
  auto tick = Clock::now();
  for (int t = 0; t < frames + 30; ++t) {
    noise.fill(input.data(), int64_t(input.size()), 0.5f);
    if (paced) {
      tick += std::chrono::microseconds(16667);
      std::this_thread::sleep_until(tick);
    }
    const auto start = Clock::now();
    stream.push(input.data(), motion.data());
    if (t >= 30) ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - start).count());
  }
  return ms;
}

}  // namespace

int main(int argc, char** argv) {
  Settings s;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const std::string value = i + 1 < argc ? argv[i + 1] : "";
    if (a == "--help" || a == "-h") {
      std::printf(
          "usage: bench_contention [--presets a,b] [--frames N] [--backend NAME] [--threads 1,2]\n"
          "                        [--nice N]   (the tracker thread's niceness; load at 0)\n"
          "                        [--realtime-priority 1,0] (SCHED_FIFO priority of the pushes,\n"
          "                        one row each; 0: the thread's own policy; default: the\n"
          "                        tracker's, then 0)\n"
          "                        [--steps N]  (DDIM steps per frame; default: the preset's)\n"
          "  Single-stream latency of the engine per thread count and push priority, quiet\n"
          "  and with one busy thread per core beside it, side by side in one run.\n");
      return 0;
    } else if (a == "--presets") {
      s.presets = split(value), ++i;
    } else if (a == "--realtime-priority") {
      s.priorities.clear();
      for (const auto& p : split(value)) s.priorities.push_back(std::clamp(std::stoi(p), 0, 99));
      ++i;
    } else if (a == "--nice") {
      s.nice = std::stoi(value), ++i;
    } else if (a == "--frames") {
      s.frames = std::max(10, std::stoi(value)), ++i;
    } else if (a == "--steps") {
      s.steps = std::max(0, std::stoi(value)), ++i;
    } else if (a == "--backend") {
      s.backend = value, ++i;
    } else if (a == "--threads") {
      s.threads.clear();
      for (const auto& t : split(value)) s.threads.push_back(std::max(1, std::stoi(t)));
      ++i;
    } else {
      std::fprintf(stderr, "bench_contention: unknown argument '%s' (see --help)\n", a.c_str());
      return 2;
    }
  }
  // The niceness of this (the tracker's) thread only; the load's threads are created after.
  if (s.nice != 0 && setpriority(PRIO_PROCESS, pid_t(syscall(SYS_gettid)), s.nice) != 0)
    std::fprintf(stderr, "bench_contention: cannot set niceness %d (needs privileges below 0)\n", s.nice);
  try {
    const sage::engine::Backend backend = sage::engine::resolve_backend(s.backend, "--backend");
    std::printf(
        "bench_contention: backend %s, %u cores, %d frames per row; load = one busy thread "
        "per core; tracker thread nice %d\n",
        sage::engine::backend_name(backend), std::thread::hardware_concurrency(), s.frames, s.nice);
    for (int priority : s.priorities)
      if (priority > 0)
        std::printf("push priority %d: SCHED_FIFO %s\n", priority,
                    sage::engine::ScopedRealtimePriority(priority).raised()
                        ? "granted"
                        : "refused or not available: those rows run at the thread's own policy");
    for (const auto& preset : s.presets) {
      torch::manual_seed(0);
      sage::engine::ModelConfig config = sage::engine::load_model_config(preset);
      config.override_inference_steps(s.steps, preset + " with --steps " + std::to_string(s.steps));
      sage::model::SageModel model(config);
      model->eval();
      auto engine = sage::model::engine_model(*model, backend);
      std::printf("\n%s, %d DDIM steps\n%-14s %-8s %-9s %-6s %10s %10s %10s %12s\n", preset.c_str(),
                  int(config.diffusion.inference_steps), "pushes", "threads", "priority", "load", "median ms",
                  "p90 ms", "p99 ms", "p99 / quiet");
      for (bool paced : {true, false})
        for (int threads : s.threads) {
          // One quiet reference per row group: the priority cannot matter on idle cores.
          std::vector<double> quiet = stream_frames(*engine, threads, s.frames, false, paced, 0);
          const double quiet_median = percentile(quiet, 0.5);
          auto row = [&](const char* priority, bool load, const std::vector<double>& v) {
            std::printf("%-14s %-8d %-9s %-6s %10.2f %10.2f %10.2f %12.2f\n",
                        paced ? "60 Hz" : "back to back", threads, priority, load ? "busy" : "quiet",
                        percentile(v, 0.5), percentile(v, 0.9), percentile(v, 0.99),
                        percentile(v, 0.99) / quiet_median);
            std::fflush(stdout);  // rows as they come, also into a pipe
          };
          row("-", false, quiet);
          for (int priority : s.priorities) {
            std::vector<double> loaded = stream_frames(*engine, threads, s.frames, true, paced, priority);
            const std::string name = priority > 0 ? "fifo " + std::to_string(priority) : "own";
            row(name.c_str(), true, loaded);
          }
        }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_contention: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
