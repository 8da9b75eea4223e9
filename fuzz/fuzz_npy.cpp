// One .npy array: header dict, dtypes, shapes, byte orders, Fortran order, strings.
#include "fuzz_target.h"
#include "io/npy.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return sage::fuzz::refuse_only_with_sage_errors(
      [&] { sage::io::parse_npy(sage::fuzz::bytes_of(data, size), "fuzz.npy"); });
}
