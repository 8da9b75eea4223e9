// Zip archives as npz and model files hold them: central directory, ZIP64, stored and
// deflated entries, CRCs; every entry is read and parsed as an npy array.
#include "fuzz_target.h"
#include "io/npy.h"
#include "format/zip.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return sage::fuzz::refuse_only_with_sage_errors([&] {
    sage::format::ZipReader zip(sage::fuzz::bytes_of(data, size), "fuzz.npz");
    for (const auto& name : zip.names()) {
      try {
        sage::io::parse_npy(zip.read(name), "fuzz.npz[" + name + "]");
      } catch (const sage::Error&) {
      }
    }
  });
}
