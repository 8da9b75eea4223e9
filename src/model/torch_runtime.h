#pragma once
// LibTorch's process-wide setup: its thread counts, the allocator's habits, device selection and
// the BLAS it uses.
#include <c10/core/Device.h>

#include <string>

namespace sage {

// Sets intra-op (and inter-op, once) thread counts; n <= 0 means all hardware threads.
int configure_threads(int n);

// Training allocates and frees the same large activations every step; with glibc's defaults
// many of those come from fresh mappings (or a trimmed heap) whose pages fault in again each
// time. This keeps freed memory in the process instead (no mmap below 32 MiB, no trimming):
// the process's peak memory stays reserved. Process-wide; call once, before the work. False
// where the C library refused (not glibc).
bool keep_freed_memory();

// "cpu", "cuda", "cuda:1"; fails clearly, naming `where` (the option or argument), when the name
// is none of those or CUDA is asked for but not available.
c10::Device parse_device(const std::string& name, const std::string& where = "--device");

// The BLAS LibTorch dispatches to, read from its build configuration.
std::string blas_backend();

}  // namespace sage
