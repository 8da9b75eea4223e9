#include "model/torch_runtime.h"

#include <ATen/Parallel.h>
#include <ATen/Version.h>
#include <torch/cuda.h>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

#include <climits>
#include <filesystem>
#include <fstream>
#include <thread>

#include "sage/error.h"

namespace sage {

bool keep_freed_memory() {
#if defined(__GLIBC__)
  // 32 MiB is glibc's largest mmap threshold on 64-bit systems.
  return mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1 && mallopt(M_TRIM_THRESHOLD, INT_MAX) == 1;
#else
  return false;
#endif
}

int configure_threads(int n) {
  if (n <= 0) n = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  at::set_num_threads(n);
  static bool interop_set = false;
  if (!interop_set) {
    interop_set = true;
    try {
      at::set_num_interop_threads(1);
    } catch (...) {
      // Already started by an earlier parallel call; keeping its setting is harmless.
    }
  }
  return at::get_num_threads();
}

c10::Device parse_device(const std::string& name, const std::string& where) {
  c10::Device device(c10::kCPU);
  try {
    device = c10::Device(name);
  } catch (const std::exception&) {
    fail(where, "unknown device '" + name + "', expected cpu or cuda[:N]");
  }
  if (device.is_cuda() && !torch::cuda::is_available())
    fail(where, "CUDA was asked for but this LibTorch build sees no CUDA device");
  return device;
}

std::string blas_backend() {
  // LibTorch links libblas.so.3, whose provider Debian picks by alternatives; report the library
  // actually mapped into this process, which is what decides the speed.
  std::ifstream maps("/proc/self/maps");
  std::string line;
  while (std::getline(maps, line)) {
    auto pos = line.find('/');
    if (pos == std::string::npos) continue;
    std::string path = line.substr(pos);
    if (path.find("libblas") == std::string::npos && path.find("openblas") == std::string::npos &&
        path.find("libmkl") == std::string::npos)
      continue;
    std::string resolved = std::filesystem::weakly_canonical(path).string();
    if (resolved.find("openblas-openmp") != std::string::npos) return "OpenBLAS (OpenMP) " + resolved;
    if (resolved.find("openblas-pthread") != std::string::npos) return "OpenBLAS (pthreads) " + resolved;
    if (resolved.find("openblas") != std::string::npos) return "OpenBLAS " + resolved;
    if (resolved.find("mkl") != std::string::npos) return "MKL " + resolved;
    return "reference BLAS " + resolved + " (slow: install libopenblas0-openmp)";
  }
  return "built in (" +
         std::string(at::show_config().find("MKL") != std::string::npos ? "MKL" : "none found") + ")";
}

}  // namespace sage
