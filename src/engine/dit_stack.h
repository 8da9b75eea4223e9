#pragma once
// The fused DiT block stack's schedule, one for the CPU kernels of every instruction set
// (cpu_kernels.cpp: AVX-512, cpu_kernels_avx2.cpp: AVX2). Per block: modulated LayerNorm, the
// QKV product, attention per (window, head), the gated projection into the residual stream,
// modulated LayerNorm again, the GELU MLP and its gated add. One OpenMP team splits rows, weight
// panels and (window, head) pairs, with a barrier between phases. Each instruction set supplies
// the phases as `Kernels`, whose functions carry its target attribute:
//   using Activation = ...;  // what the products read: float, or uint16_t (bf16)
//   static void modulate(const float* x, int64_t width, const float* shift, const float* scale,
//                        Activation* h);                                   // one row
//   static void store(const Activation* a, int64_t rows, const Linear& w, float* y, int64_t ld,
//                     int id, int team);                                   // y = a W^T + b
//   static void gated_add(const Activation* a, int64_t rows, const Linear& w, float* x, int64_t ld,
//                         const float* gate, int id, int team);            // x += gate (a W^T + b)
//   static void gelu(const Activation* a, int64_t rows, const Linear& w, Activation* y, int64_t ld,
//                    int id, int team);                                    // y = GELU(a W^T + b)
//   static void attend(const float* qkv, int64_t tokens, int64_t width, int64_t head_size,
//                      Activation* y, float* scores);                      // one (window, head)
// Included by those two files alone, inside their SAGE_*_KERNELS builds.
#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

#include "engine/cpu_kernels.h"

namespace sage::engine::cpu_kernels::stack {

// [begin, end) of n items for thread `id` of `team`.
inline std::pair<int64_t, int64_t> share(int64_t n, int id, int team) {
  return {n * id / team, n * (id + 1) / team};
}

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

#pragma omp parallel num_threads(threads)
  {
    const int id = omp_get_thread_num(), team = omp_get_num_threads();
    const auto [row_first, row_last] = share(rows, id, team);
    const auto [pair_first, pair_last] = share(batch * heads, id, team);
    for (const auto& b : blocks) {
      const float* mod = b.modulation[step].data();
      for (int64_t r = row_first; r < row_last; ++r)
        Kernels::modulate(x + r * width, width, mod, mod + width, normed + r * width);
#pragma omp barrier
      Kernels::store(normed, rows, b.qkv, qkv, 3 * width, id, team);
#pragma omp barrier
      for (int64_t pair = pair_first; pair < pair_last; ++pair) {
        const int64_t window = pair / heads, head = pair % heads;
        Kernels::attend(qkv + window * tokens * 3 * width + head * head_size, tokens, width, head_size,
                        attended + window * tokens * width + head * head_size, scores + id * tokens);
      }
#pragma omp barrier
      Kernels::gated_add(attended, rows, b.proj, x, width, mod + 2 * width, id, team);
#pragma omp barrier
      for (int64_t r = row_first; r < row_last; ++r)
        Kernels::modulate(x + r * width, width, mod + 3 * width, mod + 4 * width, normed + r * width);
#pragma omp barrier
      Kernels::gelu(normed, rows, b.fc1, act, hidden, id, team);
#pragma omp barrier
      Kernels::gated_add(act, rows, b.fc2, x, width, mod + 5 * width, id, team);
#pragma omp barrier
    }
  }
}

}  // namespace sage::engine::cpu_kernels::stack
