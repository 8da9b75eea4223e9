#pragma once
// The kernels of the engine's AVX-512 backends (engine/backend.h), on weights packed once.
//
// Linear layers for few rows on weights packed once, in float32 (linear_f32) or bf16
// (linear_bf16, backend avx512-bf16): library GEMMs repack the weight matrix on every call, which
// at 10 rows costs more than the product itself.
//
// Fused DiT blocks (run_blocks): a stack of DiT blocks without one operator call per step.
// At 10 latent tokens per window a block's products have 10 rows, where library GEMMs are far
// from peak and the ~15 operator dispatches of a block cost as much as its arithmetic. Here one
// call runs a whole stack of blocks on the worker pool (worker_pool.h), four jobs per block
// (engine/dit_stack.h): each product with its epilogue fused (bias; GELU for fc1; gated residual
// add for proj and fc2) on packed weights, LayerNorm + modulate before qkv and fc1, attention per
// head right after that head's qkv columns.
// Three variants: bf16 activations and weights with the AVX512-BF16 pair dot product (backend
// avx512-bf16), the same on 7-bit weights (avx512-q7), or float32 throughout with AVX-512 F
// (backend avx512). Residual stream, LayerNorm statistics, softmax and accumulation are float32
// in all three; product outputs are not rounded to bf16 before the residual. Compiled with
// target attributes and chosen at run time, so the build runs on any CPU (and other
// architectures get the stubs below). The backend tables avx512, avx512-bf16, avx512-q7
// (cpu_kernels.cpp) and avx2 (cpu_kernels_avx2.cpp) hand these layouts out as the handles below.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "engine/backend.h"

namespace sage::engine::cpu_kernels {

// True when this build has the kernels and the CPU has AVX512-BF16.
bool bf16_available();

// A linear layer's weight (out, in) in bf16 (round to nearest even), in panels of 32 output
// columns, each (in/2, 32, 2): the operand layout of the bf16 pair dot product.
struct PackedLinear {
  int64_t in = 0, out = 0;
  std::vector<uint16_t> panels;
  std::vector<float> bias;
};
// Whether a layer (out, in) takes that layout: `in` even, `out` a multiple of 32.
bool fits_bf16_layout(int64_t out, int64_t in);
// weight (out, in) row-major, bias (out) or null (zeros); fails unless fits_bf16_layout.
PackedLinear pack_linear(const float* weight, const float* bias, int64_t out, int64_t in);
// y (rows, out) = x (rows, in) W^T + b, or y += x W^T + b when `accumulate`: x rounded to bf16,
// products accumulated in float32. Needs bf16_available().
void linear_bf16(const float* x, int64_t rows, const PackedLinear& w, float* y, bool accumulate, int threads);

// A linear layer's weight (out, in) in 7 bits per weight (backend avx512-q7): each output
// column's weights w ~ offset + 128 scale + scale u, u in 0..127 spread over the column's range
// (round to nearest), in panels of 32 columns, each (in/2, 64 bytes). In a register a byte u
// becomes the bf16 value 128 + u (0x43 above it) in one instruction, so the products run as
// bf16 pair dot products on half the bytes; the 128 comes back out through the row's sum:
// x . w = scale (x . (128 + u)) + offset sum(x). The bytes of a panel row are ordered so that
// the interleave of each 128-bit lane gives the pair layout of PackedLinear.
struct PackedLinearQ7 {
  int64_t in = 0, out = 0;
  std::vector<uint8_t> panels;
  std::vector<float> bias, scale, offset;  // (out) each
};
// weight (out, in) row-major, bias (out) or null (zeros); fails unless fits_bf16_layout.
PackedLinearQ7 pack_linear_q7(const float* weight, const float* bias, int64_t out, int64_t in);
// As linear_bf16, on 7-bit weights: one layer of the DiT stack's products (the tests check the
// layout with it). Needs bf16_available().
void linear_q7(const float* x, int64_t rows, const PackedLinearQ7& w, float* y, bool accumulate, int threads);

// A float32 linear layer (out, in) in panels of 32 output columns, each (in, 32); the last
// panel zero-padded.
struct PackedLinearF32 {
  int64_t in = 0, out = 0;
  std::vector<float> panels;
  std::vector<float> bias;  // (out), zeros when the layer has none
};
PackedLinearF32 pack_linear_f32(const float* weight, const float* bias, int64_t out, int64_t in);

// y (rows, out) = x (rows, in) W^T + b, or y += x W^T + b when `accumulate`. Needs
// float32_available().
void linear_f32(const float* x, int64_t rows, const PackedLinearF32& w, float* y, bool accumulate,
                int threads);
bool float32_available();  // this build has the kernels and the CPU AVX-512 F

template <typename Linear>
struct BlockOf {
  Linear qkv, proj, fc1, fc2;  // queries of qkv pre-scaled by head_size^-1/2
  // Per DDIM step, 6 * width floats: shift1, 1 + scale1, gate1, shift2, 1 + scale2, gate2.
  std::vector<std::vector<float>> modulation;
};
using Block = BlockOf<PackedLinear>;        // bf16 products (AVX512-BF16)
using BlockF32 = BlockOf<PackedLinearF32>;  // float32 products (AVX-512 F)
using BlockQ7 = BlockOf<PackedLinearQ7>;    // bf16 products on 7-bit weights (AVX512-BF16)

// Whether blocks of this shape can run here with bf16 or float32 products (widths multiples of
// 32, head size a multiple of 16, the CPU's instructions).
bool supports(int64_t width, int64_t heads, int64_t hidden, bool bf16);

// x (batch * tokens, width) float32, updated in place by every block at DDIM step `step`,
// on up to `threads` threads.
void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<Block>& blocks, size_t step, int threads);
void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<BlockF32>& blocks, size_t step, int threads);
void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<BlockQ7>& blocks, size_t step, int threads);

// The backends' handles: a float32 linear layer (avx2, avx512), a fused stack of blocks.
struct LinearHandle final : PackedWeights {
  PackedLinearF32 w;
};
template <typename Block>
struct StackHandle final : PackedWeights {
  DitShape shape;
  std::vector<Block> blocks;
};
std::shared_ptr<const PackedWeights> pack_linear_handle(const float* weight, const float* bias, int64_t out,
                                                        int64_t in);
std::shared_ptr<const PackedWeights> pack_stack_f32(const DitShape& shape,
                                                    std::vector<DitBlockWeights> blocks);

// The same float32 products and blocks with AVX2 and FMA (engine/cpu_kernels_avx2.cpp, backend
// avx2): for the many CPUs without AVX-512. Same packed weights, same results up to rounding.
namespace avx2 {
bool available();  // this build has the kernels and the CPU AVX2 and FMA
bool supports(int64_t width, int64_t heads, int64_t hidden);
void linear_f32(const float* x, int64_t rows, const PackedLinearF32& w, float* y, bool accumulate,
                int threads);
void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<BlockF32>& blocks, size_t step, int threads);
}  // namespace avx2

}  // namespace sage::engine::cpu_kernels
