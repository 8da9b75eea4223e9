#pragma once
// The engine's compute backends, one value resolved once per model:
//   generic      portable C++ (loops the compiler vectorises), float32, runs everywhere
//   avx2         float32 kernels for AVX2 + FMA (engine/cpu_kernels_avx2.cpp)
//   avx512       float32 kernels for AVX-512 F (engine/cpu_kernels.h)
//   avx512-bf16  the DiT blocks with bf16 products (AVX512-BF16), the rest as avx512
#include <string>
#include <vector>

namespace sage::engine {

enum class Backend { Generic, Avx2, Avx512, Avx512Bf16 };  // slowest to fastest

const char* backend_name(Backend backend);  // "generic", "avx2", "avx512", "avx512-bf16"
bool backend_available(Backend backend);    // this build and this CPU can run it
Backend best_backend();                     // the fastest available
std::vector<Backend> available_backends();  // generic first
// "auto" (the best available) or a backend's name; fails, naming `where`, for an unknown name
// or one this CPU cannot run.
Backend resolve_backend(const std::string& name, const std::string& where);

}  // namespace sage::engine
