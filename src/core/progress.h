#pragma once
// A terminal progress bar with rate and ETA for every long-running command. Writes to stderr,
// redraws at most ~10 times a second, and prints plain lines when stderr is not a terminal.
#include <chrono>
#include <cstdint>
#include <string>

namespace sage {

class Progress {
 public:
  Progress(std::string label, int64_t total, std::string unit = "it");
  ~Progress();
  void update(int64_t done, const std::string& extra = "");
  void advance(int64_t n = 1, const std::string& extra = "") { update(done_ + n, extra); }
  void finish(const std::string& extra = "");
  double elapsed_seconds() const;

 private:
  void draw(bool final_line);
  std::string label_, unit_, extra_;
  int64_t total_, done_ = 0;
  bool tty_, finished_ = false;
  std::chrono::steady_clock::time_point start_, last_draw_;
};

// "1m05s", "2h03m", "12.3s"
std::string format_duration(double seconds);

}  // namespace sage
