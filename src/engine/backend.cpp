#include "engine/backend.h"

#include "engine/cpu_kernels.h"
#include "sage/error.h"

namespace sage::engine {

namespace {
constexpr Backend kAllBackends[] = {Backend::Generic, Backend::Avx2, Backend::Avx512, Backend::Avx512Bf16};

const char* instructions_of(Backend b) {
  switch (b) {
    case Backend::Generic: return "nothing";
    case Backend::Avx2: return "AVX2 and FMA";
    case Backend::Avx512: return "AVX-512";
    case Backend::Avx512Bf16: return "AVX512-BF16";
  }
  return "?";
}
}  // namespace

const char* backend_name(Backend backend) {
  switch (backend) {
    case Backend::Generic: return "generic";
    case Backend::Avx2: return "avx2";
    case Backend::Avx512: return "avx512";
    case Backend::Avx512Bf16: return "avx512-bf16";
  }
  return "?";
}

bool backend_available(Backend backend) {
  switch (backend) {
    case Backend::Generic: return true;
    case Backend::Avx2: return cpu_kernels::avx2::available();
    case Backend::Avx512: return cpu_kernels::float32_available();
    case Backend::Avx512Bf16: return cpu_kernels::bf16_available();
  }
  return false;
}

std::vector<Backend> available_backends() {
  std::vector<Backend> out;
  for (Backend b : kAllBackends)
    if (backend_available(b)) out.push_back(b);
  return out;
}

Backend best_backend() { return available_backends().back(); }

Backend resolve_backend(const std::string& name, const std::string& where) {
  if (name == "auto") return best_backend();
  for (Backend b : kAllBackends) {
    if (name != backend_name(b)) continue;
    if (!backend_available(b))
      fail(
          where, std::string("backend '") + name + "' needs a CPU with " + instructions_of(b) +
                     "; this one runs: " + [] {
                       std::string list;
                       for (Backend a : available_backends())
                         list += (list.empty() ? "" : ", ") + std::string(backend_name(a));
                       return list;
                     }());
    return b;
  }
  fail(where, "unknown backend '" + name + "' (expected auto, generic, avx2, avx512 or avx512-bf16)");
}

}  // namespace sage::engine
