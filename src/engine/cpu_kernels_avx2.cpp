// The float32 kernels of engine/cpu_kernels.h for AVX2 + FMA (backend avx2): the panels of
// pack_linear_f32 (32 output columns, four ymm registers) and the fused DiT block stack, as the
// AVX-512 float32 variant does them, with 8-lane vectors. Why a second set: most desktop and
// laptop CPUs (AMD before Zen 4, Intel client cores since Alder Lake) have no AVX-512, and there
// the generic loops keep their accumulators in memory (about 7 GFLOP/s on 2 cores).
#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "engine/cpu_kernels.h"

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 12
#define SAGE_AVX2_KERNELS 1
#include <immintrin.h>

#include "engine/dit_stack.h"
#define SAGE_AVX2 __attribute__((target("avx2,fma")))
#endif

namespace sage::engine::cpu_kernels::avx2 {

#ifdef SAGE_AVX2_KERNELS
namespace {

constexpr int64_t kPanel = 32;         // pack_linear_f32's panel: four ymm accumulators per row
constexpr int kTileRows = 3;           // rows per micro-tile: 12 accumulators + broadcast + weights
constexpr int64_t kRowBlock = 240;     // rows whose activations stay in cache across panels
constexpr int64_t kPrefetchRows = 96;  // panel rows (128 bytes each) fetched ahead, as for AVX-512

// Lanes [0, n) of 8 set (n may be <= 0 or >= 8).
SAGE_AVX2 inline __m256i lanes_below(int n) {
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
}

SAGE_AVX2 inline __m256 exp_ps(__m256 x) {  // e^x, relative error ~1e-7 over float range
  x = _mm256_max_ps(_mm256_min_ps(x, _mm256_set1_ps(88.0f)), _mm256_set1_ps(-87.0f));
  const __m256 t = _mm256_mul_ps(x, _mm256_set1_ps(1.4426950408889634f));
  const __m256 n = _mm256_round_ps(t, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  const __m256 f = _mm256_sub_ps(t, n);  // 2^f on [-0.5, 0.5] by Taylor series of e^(f ln 2)
  __m256 p = _mm256_set1_ps(1.5252733804059841e-05f);
  p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(1.5403530393381609e-04f));
  p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(1.3333558146428443e-03f));
  p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(9.6181291076284772e-03f));
  p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(5.5504108664821580e-02f));
  p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(2.4022650695910071e-01f));
  p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(6.9314718055994531e-01f));
  p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(1.0f));
  // 2^n from the exponent bits: n in [-126, 127] after the clamp.
  const __m256i bits = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(p, _mm256_castsi256_ps(bits));
}

// GELU, tanh approximation: 0.5 v (1 + tanh(u)) = v / (1 + e^(-2u)), u = sqrt(2/pi)(v + 0.044715 v^3).
SAGE_AVX2 inline __m256 gelu_tanh_ps(__m256 v) {
  const __m256 v3 = _mm256_mul_ps(_mm256_mul_ps(v, v), v);
  const __m256 u =
      _mm256_mul_ps(_mm256_set1_ps(0.7978845608028654f), _mm256_fmadd_ps(v3, _mm256_set1_ps(0.044715f), v));
  const __m256 e = exp_ps(_mm256_mul_ps(u, _mm256_set1_ps(-2.0f)));
  return _mm256_div_ps(v, _mm256_add_ps(_mm256_set1_ps(1.0f), e));
}

SAGE_AVX2 inline float reduce_add(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

enum class Epilogue { kStore, kAccumulate, kGelu, kGatedAdd };

struct Output {
  float* y = nullptr;           // kStore, kAccumulate, kGelu: the result; kGatedAdd: the residual
  int64_t ld = 0;               // row stride of the output, elements
  const float* gate = nullptr;  // kGatedAdd: (out)
};

// Rows [row, row + R) of a (rows, in) times one zero-padded weight panel, with the epilogue on
// the panel's `cols` valid columns (kGelu and kGatedAdd: all 32). Step k fetches the weights
// kPrefetchRows rows ahead, or from k - `fetch` rows into `then` (what this worker reads next)
// once that runs past the end of the panels it reads now.
template <int R, Epilogue E>
SAGE_AVX2 void tile(const float* a, int64_t in, const float* panel, int64_t fetch, const char* then,
                    const float* bias, int64_t col, int cols, int64_t row, const Output& out) {
  // Four 1-D accumulator arrays, not one 2-D one: GCC keeps these in registers (a 2-D array
  // went to the stack on every step).
  __m256 acc0[R], acc1[R], acc2[R], acc3[R];
  _Pragma("GCC unroll 4") for (int r = 0; r < R; ++r) {
    acc0[r] = acc1[r] = acc2[r] = acc3[r] = _mm256_setzero_ps();
  }
  const float* x = a + row * in;
  // Weights stream from memory once per pass: fetch ahead of the hardware prefetcher.
  const char* ahead = reinterpret_cast<const char*>(panel) + kPrefetchRows * 128;
  for (int64_t k = 0; k < in; ++k) {
    const float* w = panel + k * kPanel;
    const char* next = k < fetch ? ahead + k * 128 : then + (k - fetch) * 128;
    _mm_prefetch(next, _MM_HINT_T0);
    _mm_prefetch(next + 64, _MM_HINT_T0);
    const __m256 w0 = _mm256_loadu_ps(w), w1 = _mm256_loadu_ps(w + 8);
    const __m256 w2 = _mm256_loadu_ps(w + 16), w3 = _mm256_loadu_ps(w + 24);
    _Pragma("GCC unroll 4") for (int r = 0; r < R; ++r) {
      const __m256 v = _mm256_broadcast_ss(x + r * in + k);
      acc0[r] = _mm256_fmadd_ps(v, w0, acc0[r]);
      acc1[r] = _mm256_fmadd_ps(v, w1, acc1[r]);
      acc2[r] = _mm256_fmadd_ps(v, w2, acc2[r]);
      acc3[r] = _mm256_fmadd_ps(v, w3, acc3[r]);
    }
  }
  __m256i valid[4];
  __m256 b[4];
  _Pragma("GCC unroll 4") for (int j = 0; j < 4; ++j) {
    valid[j] = lanes_below(cols - 8 * j);
    b[j] = _mm256_maskload_ps(bias + 8 * j, valid[j]);  // the bias is not padded
  }
  _Pragma("GCC unroll 4") for (int r = 0; r < R; ++r) {
    float* y = out.y + (row + r) * out.ld + col;
    const __m256 sums[4] = {acc0[r], acc1[r], acc2[r], acc3[r]};
    _Pragma("GCC unroll 4") for (int j = 0; j < 4; ++j) {
      __m256 v = _mm256_add_ps(sums[j], b[j]);
      if constexpr (E == Epilogue::kStore || E == Epilogue::kAccumulate) {
        if constexpr (E == Epilogue::kAccumulate)
          v = _mm256_add_ps(v, _mm256_maskload_ps(y + 8 * j, valid[j]));
        _mm256_maskstore_ps(y + 8 * j, valid[j], v);
      } else if constexpr (E == Epilogue::kGelu) {
        _mm256_storeu_ps(y + 8 * j, gelu_tanh_ps(v));
      } else {
        _mm256_storeu_ps(y + 8 * j, _mm256_fmadd_ps(v, _mm256_loadu_ps(out.gate + col + 8 * j),
                                                    _mm256_loadu_ps(y + 8 * j)));
      }
    }
  }
}

template <Epilogue E, int R = kTileRows>
SAGE_AVX2 void tile_rows(int rows, const float* a, int64_t in, const float* panel, int64_t fetch,
                         const char* then, const float* bias, int64_t col, int cols, int64_t row,
                         const Output& out) {
  if constexpr (R > 1) {
    if (rows < R) return tile_rows<E, R - 1>(rows, a, in, panel, fetch, then, bias, col, cols, row, out);
  }
  tile<R, E>(a, in, panel, fetch, then, bias, col, cols, row, out);
}

// Output panels `panels` of a (rows, in) times w, every row; out points at row 0. The fetches
// ahead run on into panel `then` of w, the one read next.
template <Epilogue E>
SAGE_AVX2 void product(const float* a, int64_t rows, const PackedLinearF32& w, const Output& out,
                       stack::Panels panels, int64_t then) {
  const int64_t panel_size = w.in * kPanel;  // w.in rows of 128 bytes
  const char* next = reinterpret_cast<const char*>(w.panels.data() + then * panel_size);
  for (int64_t block = 0; block < rows; block += kRowBlock) {
    const int64_t block_end = std::min(rows, block + kRowBlock);
    for (int64_t p = panels.first; p < panels.last; ++p) {
      const int cols = int(std::min<int64_t>(kPanel, w.out - p * kPanel));
      const int64_t fetch = (panels.last - p) * w.in - kPrefetchRows;
      for (int64_t row = block; row < block_end; row += kTileRows)
        tile_rows<E>(int(std::min<int64_t>(kTileRows, block_end - row)), a, w.in,
                     w.panels.data() + p * panel_size, fetch, next, w.bias.data() + p * kPanel, p * kPanel,
                     cols, row, out);
    }
  }
}

// h = LayerNorm(x) * scale + shift (eps 1e-6, no affine of its own), one row; width % 8 == 0.
SAGE_AVX2 void norm_modulate(const float* x, int64_t width, const float* shift, const float* scale,
                             float* h) {
  __m256 sum = _mm256_setzero_ps();
  for (int64_t i = 0; i < width; i += 8) sum = _mm256_add_ps(sum, _mm256_loadu_ps(x + i));
  const __m256 m = _mm256_set1_ps(reduce_add(sum) / float(width));
  __m256 sq = _mm256_setzero_ps();
  for (int64_t i = 0; i < width; i += 8) {
    const __m256 d = _mm256_sub_ps(_mm256_loadu_ps(x + i), m);
    sq = _mm256_fmadd_ps(d, d, sq);
  }
  const __m256 rstd = _mm256_set1_ps(1.0f / std::sqrt(reduce_add(sq) / float(width) + 1e-6f));
  for (int64_t i = 0; i < width; i += 8) {
    const __m256 n = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(x + i), m), rstd);
    _mm256_storeu_ps(h + i, _mm256_fmadd_ps(n, _mm256_loadu_ps(scale + i), _mm256_loadu_ps(shift + i)));
  }
}

// Softmax attention of one (window, head): q (pre-scaled), k, v rows of qkv (stride 3 W), the
// result into y (stride W); head_size % 8 == 0. `scores` holds tokens floats.
SAGE_AVX2 void attend(const float* qkv, int64_t tokens, int64_t width, int64_t head_size, float* y,
                      float* scores) {
  const int64_t stride = 3 * width;
  for (int64_t i = 0; i < tokens; ++i) {
    const float* q = qkv + i * stride;
    float top = -1e30f;
    for (int64_t j = 0; j < tokens; ++j) {
      const float* k = qkv + j * stride + width;
      __m256 dot = _mm256_setzero_ps();
      for (int64_t d = 0; d < head_size; d += 8)
        dot = _mm256_fmadd_ps(_mm256_loadu_ps(q + d), _mm256_loadu_ps(k + d), dot);
      scores[j] = reduce_add(dot);
      top = std::max(top, scores[j]);
    }
    float total = 0;
    for (int64_t j = 0; j < tokens; ++j) total += scores[j] = std::exp(scores[j] - top);
    const __m256 inv = _mm256_set1_ps(1.0f / total);
    for (int64_t d = 0; d < head_size; d += 8) {
      __m256 acc = _mm256_setzero_ps();
      for (int64_t j = 0; j < tokens; ++j)
        acc = _mm256_fmadd_ps(_mm256_set1_ps(scores[j]), _mm256_loadu_ps(qkv + j * stride + 2 * width + d),
                              acc);
      _mm256_storeu_ps(y + i * width + d, _mm256_mul_ps(acc, inv));
    }
  }
}

// The phases of stack::run, float32 throughout.
struct Kernels {
  using Activation = float;
  SAGE_AVX2 static void modulate(const float* x, int64_t width, const float* shift, const float* scale,
                                 float* h) {
    norm_modulate(x, width, shift, scale, h);
  }
  SAGE_AVX2 static void store(const float* a, int64_t rows, const PackedLinearF32& w, float* y, int64_t ld,
                              stack::Panels panels, int64_t then) {
    product<Epilogue::kStore>(a, rows, w, {y, ld, nullptr}, panels, then);
  }
  SAGE_AVX2 static void gated_add(const float* a, int64_t rows, const PackedLinearF32& w, float* x,
                                  int64_t ld, const float* gate, stack::Panels panels) {
    product<Epilogue::kGatedAdd>(a, rows, w, {x, ld, gate}, panels, panels.last);
  }
  SAGE_AVX2 static void gelu(const float* a, int64_t rows, const PackedLinearF32& w, float* y, int64_t ld,
                             stack::Panels panels) {
    product<Epilogue::kGelu>(a, rows, w, {y, ld, nullptr}, panels, panels.last);
  }
  SAGE_AVX2 static void attend(const float* qkv, int64_t tokens, int64_t width, int64_t head_size, float* y,
                               float* scores) {
    avx2::attend(qkv, tokens, width, head_size, y, scores);
  }
};

}  // namespace

bool available() { return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"); }

bool supports(int64_t width, int64_t heads, int64_t hidden) {
  return available() && heads > 0 && width % kPanel == 0 && hidden % kPanel == 0 && width % heads == 0 &&
         (width / heads) % 8 == 0;
}

void linear_f32(const float* x, int64_t rows, const PackedLinearF32& w, float* y, bool accumulate,
                int threads) {
  const Output out{y, w.out, nullptr};
  // Threads only where the product is worth waking them for (as the generic loops).
  const bool parallel = threads > 1 && rows * w.in * w.out >= (1 << 16);
  // As the DiT stack's products: one contiguous stream of panels per thread.
  thread_local std::vector<stack::Panels> ranges;
  stack::split((w.out + kPanel - 1) / kPanel, parallel ? threads : 1, ranges);
  const stack::Panels* range = ranges.data();
  worker_pool().parallel_for(int64_t(ranges.size()), threads, [&](int64_t part, int) {
    if (accumulate) {
      product<Epilogue::kAccumulate>(x, rows, w, out, range[part], range[part].last);
    } else {
      product<Epilogue::kStore>(x, rows, w, out, range[part], range[part].last);
    }
  });
}

void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<BlockF32>& blocks, size_t step, int threads) {
  stack::run<Kernels>(x, batch, tokens, width, heads, blocks, step, threads);
}

#else  // no AVX2 kernel in this build: the generic backend runs instead

bool available() { return false; }
bool supports(int64_t, int64_t, int64_t) { return false; }
void linear_f32(const float*, int64_t, const PackedLinearF32&, float*, bool, int) {
  throw std::logic_error("cpu_kernels::avx2::linear_f32: not built for this CPU");
}
void run_blocks(float*, int64_t, int64_t, int64_t, int64_t, const std::vector<BlockF32>&, size_t, int) {
  throw std::logic_error("cpu_kernels::avx2::run_blocks: not built for this CPU");
}

#endif

namespace {

void linear(const PackedWeights& w, const float* x, int64_t rows, float* y, bool accumulate, int threads) {
  avx2::linear_f32(x, rows, static_cast<const LinearHandle&>(w).w, y, accumulate, threads);
}

bool stack_supports(const DitShape& s) { return supports(s.width, s.heads, s.hidden); }

void run_stack(const PackedWeights& packed, float* x, int64_t batch, int64_t tokens, size_t step,
               int threads) {
  const auto& s = static_cast<const StackHandle<BlockF32>&>(packed);
  avx2::run_blocks(x, batch, tokens, s.shape.width, s.shape.heads, s.blocks, step, threads);
}

}  // namespace

}  // namespace sage::engine::cpu_kernels::avx2

namespace sage::engine {

// The layouts of avx512's float32 kernels, with 8-lane products.
const BackendTable& avx2_backend() {
  namespace a = cpu_kernels::avx2;
  static const BackendTable table{Backend::Avx2,
                                  "avx2",
                                  4,
                                  "AVX2 and FMA",
                                  a::available,
                                  cpu_kernels::pack_linear_handle,
                                  a::linear,
                                  a::stack_supports,
                                  cpu_kernels::pack_stack_f32,
                                  a::run_stack};
  return table;
}

}  // namespace sage::engine
