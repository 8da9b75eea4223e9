// Model configurations (presets and the config inside every .sage file): JSON, every field's
// type and range.
#include "fuzz_target.h"
#include "engine/config.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return sage::fuzz::refuse_only_with_sage_errors(
      [&] { sage::engine::parse_model_config(sage::fuzz::bytes_of(data, size), "fuzz.json"); });
}
