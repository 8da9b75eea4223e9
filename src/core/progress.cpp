#include "core/progress.h"

#include <unistd.h>

#include <cstdio>

namespace sage {

std::string format_duration(double s) {
  char buf[32];
  if (s < 60) {
    std::snprintf(buf, sizeof buf, "%.1fs", s);
  } else if (s < 3600) {
    std::snprintf(buf, sizeof buf, "%dm%02ds", int(s) / 60, int(s) % 60);
  } else {
    std::snprintf(buf, sizeof buf, "%dh%02dm", int(s) / 3600, (int(s) % 3600) / 60);
  }
  return buf;
}

Progress::Progress(std::string label, int64_t total, std::string unit)
    : label_(std::move(label)),
      unit_(std::move(unit)),
      total_(total),
      tty_(isatty(2)),
      start_(std::chrono::steady_clock::now()),
      last_draw_(start_) {}

Progress::~Progress() {
  if (!finished_) finish();
}

double Progress::elapsed_seconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void Progress::update(int64_t done, const std::string& extra) {
  done_ = done;
  if (!extra.empty()) extra_ = extra;
  auto now = std::chrono::steady_clock::now();
  double since = std::chrono::duration<double>(now - last_draw_).count();
  if (since < (tty_ ? 0.1 : 10.0) && done_ < total_) return;
  last_draw_ = now;
  draw(false);
}

void Progress::finish(const std::string& extra) {
  if (finished_) return;
  if (!extra.empty()) extra_ = extra;
  finished_ = true;
  draw(true);
}

void Progress::draw(bool final_line) {
  double t = elapsed_seconds();
  double rate = t > 0 ? done_ / t : 0.0;
  double eta = (rate > 0 && total_ > done_) ? (total_ - done_) / rate : 0.0;
  int width = 24;
  int filled = total_ > 0 ? int(width * double(done_) / double(total_)) : 0;
  if (filled > width) filled = width;
  std::string bar(filled, '#');
  bar += std::string(width - filled, '.');
  char line[512];
  std::snprintf(line, sizeof line, "%s [%s] %lld/%lld %s  %.1f %s/s  %s %s  %s", label_.c_str(), bar.c_str(),
                (long long)done_, (long long)total_, unit_.c_str(), rate, unit_.c_str(),
                final_line ? "took" : "eta", format_duration(final_line ? t : eta).c_str(), extra_.c_str());
  if (tty_) {
    std::fprintf(stderr, "\r\033[K%s%s", line, final_line ? "\n" : "");
  } else {
    std::fprintf(stderr, "%s\n", line);
  }
  std::fflush(stderr);
}

}  // namespace sage
