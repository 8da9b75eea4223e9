#pragma once
// The engine's compute backends. Each registers one table of operations (BackendTable); the
// networks hold the handles its packing returns and call its entries, never a layout of their
// own, so a backend is one table and its file:
//   generic      portable C++ (loops the compiler vectorises), float32, runs everywhere (ops.cpp)
//   avx2         float32 kernels for AVX2 + FMA (cpu_kernels_avx2.cpp)
//   avx512       float32 kernels for AVX-512 F (cpu_kernels.cpp)
//   avx512-bf16  bf16 products (AVX512-BF16) in the DiT blocks and every layer whose shape fits
//   avx512-q7    avx512-bf16 on 7-bit weights (half the bytes; chosen by name only)
//   neon         float32 linear layers for arm64 NEON (cpu_kernels_neon.cpp)
// Every build registers every backend; one whose kernels this build or CPU lacks is unavailable.
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace sage::engine {

enum class Backend { Generic, Avx2, Avx512, Avx512Bf16, Neon, Avx512Q7 };  // the registered tables

// A linear layer's weights, or a DiT stack's, in the layout of the backend that packed them:
// only that backend's entries read it.
struct PackedWeights {
  virtual ~PackedWeights() = default;
};

// A DiT block stack's shape: residual width, attention heads, MLP hidden width.
struct DitShape {
  int64_t width = 0, heads = 0, hidden = 0;
};

// One adaLN DiT block's float32 weights, row-major (out, in) as the state dict holds them, read
// while a backend packs: the query rows of qkv and their biases pre-scaled by head_size^-1/2.
struct DitBlockWeights {
  const float *qkv, *qkv_bias;    // (3 width, width), (3 width)
  const float *proj, *proj_bias;  // (width, width), (width)
  const float *fc1, *fc1_bias;    // (hidden, width), (hidden)
  const float *fc2, *fc2_bias;    // (width, hidden), (width)
  // Per DDIM step, 6 width floats: shift1, 1 + scale1, gate1, shift2, 1 + scale2, gate2.
  std::vector<std::vector<float>> modulation;
};

// One backend's operations. An entry left null is one the backend does not provide: the
// generic backend's runs instead (linear), or the stack runs op by op on the backend's linear
// (dit_stack). Each entry gets the caller's thread budget and spreads it over the engine's
// worker pool (worker_pool.h), whose helpers a preempted one cannot stall.
struct BackendTable {
  Backend id;
  const char* name;     // as --backend, TrackerOptions::backend and Python's backend= take it
  int32_t c_value;      // its sage_backend number (include/sage/sage.h)
  const char* needs;    // the instructions it needs, for errors ("AVX2 and FMA")
  bool (*available)();  // this build has its kernels and this CPU their instructions

  // weight (out, in) row-major, bias (out) or null -> the layer in this backend's layout.
  std::shared_ptr<const PackedWeights> (*pack_linear)(const float* weight, const float* bias, int64_t out,
                                                      int64_t in);
  // y (rows, out) = x (rows, in) W^T + b, or y += x W^T + b when `accumulate`; w from pack_linear.
  void (*linear)(const PackedWeights& w, const float* x, int64_t rows, float* y, bool accumulate,
                 int threads);

  // The fused DiT block stack, where dit_stack_supports(shape) (also a CPU check).
  bool (*dit_stack_supports)(const DitShape& shape);
  std::shared_ptr<const PackedWeights> (*pack_dit_stack)(const DitShape& shape,
                                                         std::vector<DitBlockWeights> blocks);
  // x (batch * tokens, width), updated in place by every block at DDIM step index `step`.
  void (*dit_stack)(const PackedWeights& stack, float* x, int64_t batch, int64_t tokens, size_t step,
                    int threads);
  // Its weights as the model holds them (float32 or bf16 rounding): "auto" may choose it. A
  // backend that quantises them (avx512-q7) runs only where named.
  bool exact = true;
};

// Each backend's table, defined in its file; the registry (backend.cpp) lists them.
const BackendTable& generic_backend();      // ops.cpp
const BackendTable& avx2_backend();         // cpu_kernels_avx2.cpp
const BackendTable& avx512_backend();       // cpu_kernels.cpp
const BackendTable& avx512_bf16_backend();  // cpu_kernels.cpp
const BackendTable& avx512_q7_backend();    // cpu_kernels.cpp
const BackendTable& neon_backend();         // cpu_kernels_neon.cpp

const BackendTable& backend_table(Backend backend);
std::vector<Backend> registered_backends();  // every table, generic first

const char* backend_name(Backend backend);  // "generic", "avx2", "avx512", "avx512-bf16", ...
bool backend_available(Backend backend);    // this build and this CPU can run it
Backend best_backend();                     // the fastest available exact one
std::vector<Backend> available_backends();  // generic first
// "auto" (the best available) or a backend's name; fails, naming `where`, for an unknown name
// or one this CPU cannot run.
Backend resolve_backend(const std::string& name, const std::string& where);
// The names resolve_backend takes: "auto", then every table's, generic first.
std::vector<std::string> backend_choices();
std::string backend_choices_listed();  // "auto, generic, avx2, avx512, avx512-bf16, neon or avx512-q7"

// The C API's sage_backend numbers: 0 is "auto", the rest each table's c_value. The name for
// `value`, or null for a number no backend has.
const char* backend_name_of_c_value(int32_t value);
// "0 (auto), 1 (generic), ... or 5 (neon)", by number.
std::string backend_c_values_listed();

}  // namespace sage::engine
