// Tracker recordings: the first byte picks CSV or JSON, the rest is the file's text (columns,
// numbers, quaternions, timestamps, gaps and resampling).
#include "fuzz_target.h"
#include "io/recording.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const char* path = data[0] & 1 ? "fuzz.json" : "fuzz.csv";
  return sage::fuzz::refuse_only_with_sage_errors(
      [&] { sage::io::parse_recording(sage::fuzz::bytes_of(data + 1, size - 1), path); });
}
