#pragma once
// Process-wide runtime settings: thread count and device selection.
#include <c10/core/Device.h>

#include <string>

namespace sage {

// Sets intra-op (and inter-op, once) thread counts; n <= 0 means all hardware threads.
int configure_threads(int n);

// "cpu", "cuda", "cuda:1"; fails clearly when CUDA is asked for but not available.
c10::Device parse_device(const std::string& name);

// The BLAS LibTorch dispatches to, read from its build configuration.
std::string blas_backend();

}  // namespace sage
