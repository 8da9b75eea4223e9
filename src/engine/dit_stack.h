#pragma once
// The fused DiT block stack's schedule, one for the CPU kernels of every instruction set
// (cpu_kernels.cpp: AVX-512, cpu_kernels_avx2.cpp: AVX2). Per block: modulated LayerNorm, the
// QKV product, attention per (window, head), the gated projection into the residual stream,
// modulated LayerNorm again, the GELU MLP and its gated add. Each phase is one job of the
// engine's worker pool (worker_pool.h) whose chunks are rows, weight panels or (window, head)
// pairs: a preempted helper holds no phase up, the caller takes the chunks it has not started. Each instruction set supplies
// the phases as `Kernels`, whose functions carry its target attribute:
//   using Activation = ...;  // what the products read: float, or uint16_t (bf16)
//   static void modulate(const float* x, int64_t width, const float* shift, const float* scale,
//                        Activation* h);                                   // one row
//   static void store(const Activation* a, int64_t rows, const Linear& w, float* y, int64_t ld,
//                     int64_t part, int64_t parts);                        // y = a W^T + b
//   static void gated_add(const Activation* a, int64_t rows, const Linear& w, float* x, int64_t ld,
//                         const float* gate, int64_t part, int64_t parts); // x += gate (a W^T + b)
//   static void gelu(const Activation* a, int64_t rows, const Linear& w, Activation* y, int64_t ld,
//                    int64_t part, int64_t parts);                         // y = GELU(a W^T + b)
//   static void attend(const float* qkv, int64_t tokens, int64_t width, int64_t head_size,
//                      Activation* y, float* scores);                      // one (window, head)
// The products write the output panels of part `part` of `parts` (share of the 32-column
// panels), every row.
// Included by those two files alone, inside their SAGE_*_KERNELS builds.
#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

#include "engine/cpu_kernels.h"
#include "engine/worker_pool.h"

namespace sage::engine::cpu_kernels::stack {

// The panel width (output columns) of every instruction set's products: one chunk of work.
constexpr int64_t kStackPanel = 32;

// Runs `blocks` on the residual stream x (batch * tokens, width) in place, at DDIM step `step`.
template <class Kernels, class Linear>
void run(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
         const std::vector<BlockOf<Linear>>& blocks, size_t step, int threads) {
  using T = typename Kernels::Activation;
  if (blocks.empty()) return;
  const int64_t rows = batch * tokens, hidden = blocks.front().fc1.out;
  const int64_t head_size = width / heads;
  threads = std::max(threads, 1);
  struct Workspace {
    std::vector<T> normed, attended, hidden;
    std::vector<float> qkv, scores;
  };
  thread_local Workspace ws;
  ws.normed.resize(size_t(rows * width));
  ws.attended.resize(size_t(rows * width));
  ws.hidden.resize(size_t(rows * hidden));
  ws.qkv.resize(size_t(rows * 3 * width));
  ws.scores.resize(size_t(threads * tokens));
  T *normed = ws.normed.data(), *attended = ws.attended.data(), *act = ws.hidden.data();
  float *qkv = ws.qkv.data(), *scores = ws.scores.data();

  // One job per phase: its chunks are rows, weight panels or (window, head) pairs, each written
  // by one worker alone, so any split gives the bodies a single thread does.
  WorkerPool& pool = worker_pool();
  const int64_t pairs = batch * heads;
  const int64_t row_parts = std::min<int64_t>(rows, 4 * int64_t(threads));
  const auto modulate = [&](const float* shift, const float* scale) {
    pool.parallel_for(threads > 1 ? row_parts : 1, threads, [&](int64_t part, int) {
      const auto [first, last] = share(rows, part, threads > 1 ? row_parts : 1);
      for (int64_t r = first; r < last; ++r)
        Kernels::modulate(x + r * width, width, shift, scale, normed + r * width);
    });
  };
  // Panel-sized chunks where threads share the product, the whole product in one otherwise.
  const auto parts = [&](int64_t out) { return threads > 1 ? (out + kStackPanel - 1) / kStackPanel : 1; };
  for (const auto& b : blocks) {
    const float* mod = b.modulation[step].data();
    modulate(mod, mod + width);
    pool.parallel_for(parts(3 * width), threads, [&](int64_t part, int) {
      Kernels::store(normed, rows, b.qkv, qkv, 3 * width, part, parts(3 * width));
    });
    pool.parallel_for(threads > 1 ? pairs : 1, threads, [&](int64_t part, int worker) {
      const auto [first, last] = share(pairs, part, threads > 1 ? pairs : 1);
      for (int64_t pair = first; pair < last; ++pair) {
        const int64_t window = pair / heads, head = pair % heads;
        Kernels::attend(qkv + window * tokens * 3 * width + head * head_size, tokens, width, head_size,
                        attended + window * tokens * width + head * head_size, scores + worker * tokens);
      }
    });
    pool.parallel_for(parts(width), threads, [&](int64_t part, int) {
      Kernels::gated_add(attended, rows, b.proj, x, width, mod + 2 * width, part, parts(width));
    });
    modulate(mod + 3 * width, mod + 4 * width);
    pool.parallel_for(parts(hidden), threads, [&](int64_t part, int) {
      Kernels::gelu(normed, rows, b.fc1, act, hidden, part, parts(hidden));
    });
    pool.parallel_for(parts(width), threads, [&](int64_t part, int) {
      Kernels::gated_add(act, rows, b.fc2, x, width, mod + 5 * width, part, parts(width));
    });
  }
}

}  // namespace sage::engine::cpu_kernels::stack
