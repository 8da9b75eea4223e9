// The neon backend (engine/backend.h): float32 linear layers for arm64, whose every core has
// NEON, on weights packed once in panels of 16 output columns, each (in, 16), the last
// zero-padded. A tile of rows x 16 columns keeps its sums in registers, where the generic loops
// keep them in memory. The DiT stack runs op by op on these products (no fused stack yet).
#include <algorithm>
#include <memory>
#include <vector>

#include "engine/backend.h"
#include "engine/worker_pool.h"

#if defined(__aarch64__)
#include <arm_neon.h>
#endif

namespace sage::engine {

// The kernels' own namespace: engine sources may be compiled as one unit (unity builds), where
// an anonymous namespace's `linear` would meet networks.cpp's.
namespace neon {

#if defined(__aarch64__)

constexpr int64_t kPanel = 16;  // output columns per panel: four q registers per row
constexpr int kTileRows = 6;    // rows per micro-tile: 24 accumulators + 4 weights + 1 of 32

struct Panels final : PackedWeights {
  int64_t in = 0, out = 0;
  std::vector<float> panels;  // (panels, in, 16)
  std::vector<float> bias;    // (panels * 16): zeros past `out`, and all zeros without a bias
};

std::shared_ptr<const PackedWeights> pack(const float* weight, const float* bias, int64_t out, int64_t in) {
  auto p = std::make_shared<Panels>();
  p->in = in;
  p->out = out;
  const int64_t panels = (out + kPanel - 1) / kPanel;
  p->panels.assign(size_t(panels * in * kPanel), 0.0f);
  p->bias.assign(size_t(panels * kPanel), 0.0f);
  if (bias) std::copy(bias, bias + out, p->bias.begin());
  for (int64_t o = 0; o < out; ++o)
    for (int64_t k = 0; k < in; ++k)
      p->panels[size_t(((o / kPanel) * in + k) * kPanel + o % kPanel)] = weight[o * in + k];
  return p;
}

// Rows [0, R) of x (stride in) times one panel into y (stride ld), its first `cols` columns.
template <int R>
void tile(const float* x, int64_t in, const float* panel, const float* bias, float* y, int64_t ld, int cols,
          bool accumulate) {
  // Four 1-D accumulator arrays, not one 2-D one, so that GCC keeps them in registers.
  float32x4_t acc0[R], acc1[R], acc2[R], acc3[R];
  _Pragma("GCC unroll 6") for (int r = 0; r < R; ++r) {
    acc0[r] = vld1q_f32(bias);
    acc1[r] = vld1q_f32(bias + 4);
    acc2[r] = vld1q_f32(bias + 8);
    acc3[r] = vld1q_f32(bias + 12);
  }
  for (int64_t k = 0; k < in; ++k) {
    const float* w = panel + k * kPanel;
    const float32x4_t w0 = vld1q_f32(w), w1 = vld1q_f32(w + 4), w2 = vld1q_f32(w + 8), w3 = vld1q_f32(w + 12);
    _Pragma("GCC unroll 6") for (int r = 0; r < R; ++r) {
      const float32x4_t v = vdupq_n_f32(x[r * in + k]);
      acc0[r] = vfmaq_f32(acc0[r], v, w0);
      acc1[r] = vfmaq_f32(acc1[r], v, w1);
      acc2[r] = vfmaq_f32(acc2[r], v, w2);
      acc3[r] = vfmaq_f32(acc3[r], v, w3);
    }
  }
  for (int r = 0; r < R; ++r) {
    float sums[kPanel];
    vst1q_f32(sums, acc0[r]);
    vst1q_f32(sums + 4, acc1[r]);
    vst1q_f32(sums + 8, acc2[r]);
    vst1q_f32(sums + 12, acc3[r]);
    float* row = y + r * ld;
    for (int c = 0; c < cols; ++c) row[c] = accumulate ? row[c] + sums[c] : sums[c];
  }
}

template <int R = kTileRows>
void tile_rows(int rows, const float* x, int64_t in, const float* panel, const float* bias, float* y,
               int64_t ld, int cols, bool accumulate) {
  if constexpr (R > 1) {
    if (rows < R) return tile_rows<R - 1>(rows, x, in, panel, bias, y, ld, cols, accumulate);
  }
  tile<R>(x, in, panel, bias, y, ld, cols, accumulate);
}

void linear(const PackedWeights& packed, const float* x, int64_t rows, float* y, bool accumulate,
            int threads) {
  const auto& w = static_cast<const Panels&>(packed);
  const int64_t panels = (w.out + kPanel - 1) / kPanel;
  // Threads only where the product is worth waking them for (as the generic loops).
  const bool parallel = threads > 1 && rows * w.in * w.out >= (1 << 16);
  worker_pool().parallel_for(parallel ? panels : 1, threads, [&](int64_t part, int) {
    const auto [first, last] = share(panels, part, parallel ? panels : 1);
    for (int64_t p = first; p < last; ++p) {
      const int cols = int(std::min(kPanel, w.out - p * kPanel));
      for (int64_t row = 0; row < rows; row += kTileRows)
        tile_rows(int(std::min<int64_t>(kTileRows, rows - row)), x + row * w.in, w.in,
                  w.panels.data() + p * w.in * kPanel, w.bias.data() + p * kPanel,
                  y + row * w.out + p * kPanel, w.out, cols, accumulate);
    }
  });
}

constexpr bool kBuilt = true;

#else  // not arm64: registered by name, never available

constexpr decltype(BackendTable::pack_linear) pack = nullptr;
constexpr decltype(BackendTable::linear) linear = nullptr;
constexpr bool kBuilt = false;

#endif

bool built() { return kBuilt; }

}  // namespace neon

const BackendTable& neon_backend() {
  static const BackendTable table{Backend::Neon, "neon",       5,       "NEON (arm64)", neon::built,
                                  neon::pack,    neon::linear, nullptr, nullptr,        nullptr};
  return table;
}

}  // namespace sage::engine
