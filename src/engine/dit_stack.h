#pragma once
// The fused DiT block stack's schedule, one for the CPU kernels of every instruction set
// (cpu_kernels.cpp: AVX-512, cpu_kernels_avx2.cpp: AVX2). Per block: modulated LayerNorm, the
// QKV product, attention per (window, head), the gated projection into the residual stream,
// modulated LayerNorm again, the GELU MLP and its gated add.
//
// Four jobs of the engine's worker pool (worker_pool.h) per block, each of independent chunks:
//   1. per (row group, head group): LayerNorm, the group's query, key and value panels, its
//      attention: a head needs no other head's columns, so attention waits for no other chunk;
//   2. per (row group, panels): the projection's gated add;
//   3. per (row group, panels): LayerNorm, fc1 with GELU;
//   4. per (row group, panels): fc2's gated add.
// A row group is whole windows. A worker normalises a row group once per job, in its own
// buffer, where a job of its own would cost a wait per block for a few microseconds of work.
// At one window per push a block's products stream their weights from memory (6 MB in the
// released DiT) for 10 rows: the fewer waits, the closer two threads stay to the memory's rate. A preempted helper holds
// no job up: the caller takes the chunks it has not started. Each instruction set supplies
// the phases as `Kernels`, whose functions carry its target attribute:
//   using Activation = ...;  // what the products read: float, or uint16_t (bf16)
//   static void modulate(const float* x, int64_t width, const float* shift, const float* scale,
//                        Activation* h);                                   // one row
//   static void store(const Activation* a, int64_t rows, const Linear& w, float* y, int64_t ld,
//                     Panels panels, int64_t then);                        // y = a W^T + b
//   static void gated_add(const Activation* a, int64_t rows, const Linear& w, float* x, int64_t ld,
//                         const float* gate, Panels panels);               // x += gate (a W^T + b)
//   static void gelu(const Activation* a, int64_t rows, const Linear& w, Activation* y, int64_t ld,
//                    Panels panels);                                       // y = GELU(a W^T + b)
//   static void attend(const float* qkv, int64_t tokens, int64_t width, int64_t head_size,
//                      Activation* y, float* scores);                      // one (window, head)
// The products write the output columns of `panels` (32 columns each) of `rows` rows from a,
// y and x, which point at the first of them. Their weights stream from memory, fetched ahead of
// use; past the last panel, store fetches from panel `then` on (the others: the next panel).
// Included by those two files alone, inside their SAGE_*_KERNELS builds.
#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

#include "engine/cpu_kernels.h"
#include "engine/worker_pool.h"

namespace sage::engine::cpu_kernels::stack {

// The panel width (output columns) of every instruction set's products.
constexpr int64_t kStackPanel = 32;
// Output panels [first, last) of a product.
struct Panels {
  int64_t first, last;
};

// Rows per row group: as many whole windows as fit, so that a group's activations stay in cache
// while the chunks of a job stream their weights.
constexpr int64_t kGroupRows = 240;

// The ranges of n units that `threads` workers claim, in the order of claiming: one range on one
// thread; else the units in `threads` contiguous streams, claim t (t < threads) taking 7/8 of
// stream t, and the rest of every stream in pieces of half what remains, taken in turn. A worker
// then reads one stream front to back, its fetches ahead running on into its own next panels
// (a stream cut into many pieces that workers take as they come costs ~15% at one window); the
// small last pieces leave no worker waiting long for another.
inline void split(int64_t n, int threads, std::vector<Panels>& ranges) {
  ranges.clear();
  if (threads == 1) {
    ranges.push_back({0, n});
    return;
  }
  for (int64_t piece = 0;; ++piece) {
    bool any = false;
    for (int t = 0; t < threads; ++t) {
      const int64_t end = n * (t + 1) / threads;
      int64_t first = n * t / threads, size = std::max<int64_t>(1, (end - first) * 7 / 8);
      for (int64_t p = 0; p < piece && first < end; ++p) {
        first += size;
        size = std::max<int64_t>(1, (end - first) / 2);
      }
      if (first >= end) continue;
      ranges.push_back({first, std::min(end, first + size)});
      any = true;
    }
    if (!any) return;
  }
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
  const int64_t group_windows = std::max<int64_t>(1, kGroupRows / tokens);
  const int64_t groups = (batch + group_windows - 1) / group_windows, group_rows = group_windows * tokens;
  // The fewest heads whose columns fill whole panels (it divides heads: width fills panels).
  int64_t heads_per_group = 1;
  while (heads_per_group * head_size % kStackPanel != 0) ++heads_per_group;
  const int64_t head_groups = heads / heads_per_group,
                head_panels = heads_per_group * head_size / kStackPanel;
  const int64_t width_panels = width / kStackPanel, hidden_panels = hidden / kStackPanel;

  struct Workspace {
    std::vector<T> normed, attended, hidden;
    std::vector<float> qkv, scores;
    std::vector<int64_t> normed_group;
    std::vector<Panels> head_split, width_split, hidden_split;
  };
  thread_local Workspace ws;
  ws.normed.resize(size_t(threads * group_rows * width));
  ws.attended.resize(size_t(rows * width));
  ws.hidden.resize(size_t(rows * hidden));
  ws.qkv.resize(size_t(rows * 3 * width));
  ws.scores.resize(size_t(threads * tokens));
  ws.normed_group.resize(size_t(threads));
  split(head_groups, threads, ws.head_split);
  split(width_panels, threads, ws.width_split);
  split(hidden_panels, threads, ws.hidden_split);
  // Helpers see the caller's buffers through these (ws is each thread's own).
  T *normed_rows = ws.normed.data(), *attended = ws.attended.data(), *act = ws.hidden.data();
  float *qkv = ws.qkv.data(), *scores = ws.scores.data();
  int64_t* normed_group = ws.normed_group.data();

  const auto first_row = [&](int64_t group) { return group * group_rows; };
  const auto group_size = [&](int64_t group) {
    return std::min(rows, first_row(group) + group_rows) - first_row(group);
  };
  // Worker `worker`'s LayerNorm of row group `group`, computed on its first chunk of that group
  // in the job (`job` clears every worker's mark).
  const auto normed = [&](int worker, int64_t group, const float* shift, const float* scale) {
    T* h = normed_rows + worker * group_rows * width;
    if (normed_group[worker] != group) {
      for (int64_t r = 0; r < group_size(group); ++r)
        Kernels::modulate(x + (first_row(group) + r) * width, width, shift, scale, h + r * width);
      normed_group[worker] = group;
    }
    return static_cast<const T*>(h);
  };
  WorkerPool& pool = worker_pool();
  // One job: body(group, units, worker) for every row group and every range of `ranges` (from
  // split), row group major, so that a worker normalises a group once.
  const auto job = [&](const std::vector<Panels>& ranges, auto&& body) {
    std::fill(normed_group, normed_group + threads, -1);
    const int64_t n = int64_t(ranges.size());
    pool.parallel_for(groups * n, threads,
                      [&](int64_t chunk, int worker) { body(chunk / n, ranges[size_t(chunk % n)], worker); });
  };

  for (const auto& b : blocks) {
    const float* mod = b.modulation[step].data();
    job(ws.head_split, [&](int64_t group, Panels head_groups_here, int worker) {
      const int64_t r0 = first_row(group), n = group_size(group);
      const T* h = normed(worker, group, mod, mod + width);
      for (int64_t g = head_groups_here.first; g < head_groups_here.last; ++g) {
        for (int64_t part = 0; part < 3; ++part) {  // query, key, value columns of these heads
          const int64_t p0 = part * width_panels + g * head_panels;
          // After the values, the next group's queries: what this worker likely reads next.
          const int64_t then = part < 2 ? p0 + width_panels : (g + 1) * head_panels;
          Kernels::store(h, n, b.qkv, qkv + r0 * 3 * width, 3 * width, Panels{p0, p0 + head_panels}, then);
        }
        for (int64_t window = r0 / tokens; window < (r0 + n) / tokens; ++window)
          for (int64_t head = g * heads_per_group; head < (g + 1) * heads_per_group; ++head)
            Kernels::attend(qkv + window * tokens * 3 * width + head * head_size, tokens, width, head_size,
                            attended + window * tokens * width + head * head_size, scores + worker * tokens);
      }
    });
    job(ws.width_split, [&](int64_t group, Panels panels, int) {
      const int64_t r0 = first_row(group);
      Kernels::gated_add(attended + r0 * width, group_size(group), b.proj, x + r0 * width, width,
                         mod + 2 * width, panels);
    });
    job(ws.hidden_split, [&](int64_t group, Panels panels, int worker) {
      const int64_t r0 = first_row(group);
      Kernels::gelu(normed(worker, group, mod + 3 * width, mod + 4 * width), group_size(group), b.fc1,
                    act + r0 * hidden, hidden, panels);
    });
    job(ws.width_split, [&](int64_t group, Panels panels, int) {
      const int64_t r0 = first_row(group);
      Kernels::gated_add(act + r0 * hidden, group_size(group), b.fc2, x + r0 * width, width, mod + 5 * width,
                         panels);
    });
  }
}

}  // namespace sage::engine::cpu_kernels::stack
