#pragma once
// Shared by the fuzz targets: a parser may refuse its input only with sage::Error (its clear
// message); anything else, a crash, a leak, a hang or an allocation over libFuzzer's
// -malloc_limit_mb, is a finding.
#include <cstddef>
#include <cstdint>
#include <string>

#include "sage/error.h"

namespace sage::fuzz {

inline std::string bytes_of(const uint8_t* data, size_t size) {
  return std::string(reinterpret_cast<const char*>(data), size);
}

template <typename F>
int refuse_only_with_sage_errors(F&& parse) {
  try {
    parse();
  } catch (const sage::Error&) {
  }
  return 0;
}

}  // namespace sage::fuzz
