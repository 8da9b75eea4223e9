#include "engine/cpu_kernels.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>
#include <type_traits>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 12
#define SAGE_CPU_KERNELS 1
// GCC 12's AVX-512 reductions start from _mm512_undefined_*: a false "used uninitialized".
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>

#include "engine/dit_stack.h"
// One target for both variants: the float32 instantiations contain no BF16 instruction.
#define SAGE_BF16 __attribute__((target("avx512f,avx512bw,avx512dq,avx512vl,avx512bf16,fma")))
#endif

namespace sage::engine::cpu_kernels {
namespace {

constexpr int64_t kPanel = 32;      // output columns per panel: two zmm accumulators per row
constexpr int kTileRows = 12;       // rows per micro-tile: 24 accumulators + 2 weights + 1
constexpr int64_t kRowBlock = 240;  // rows whose activations stay in cache across panels
// Weights fetched ahead: 12 KB, the fastest of 512 bytes to 24 KB when the weights stream from
// memory (2.8 -> 1.9 ms per 12-block pass of the released DiT at 10 rows, bf16).
constexpr int64_t kPrefetchBytes = 96 * 128;

uint16_t to_bf16(float f) {  // round to nearest even, as LibTorch's conversion
  uint32_t u;
  std::memcpy(&u, &f, 4);
  if ((u & 0x7fffffffu) > 0x7f800000u) return uint16_t((u >> 16) | 0x40);  // quiet NaN
  u += 0x7fffu + ((u >> 16) & 1u);
  return uint16_t(u >> 16);
}

}  // namespace

bool fits_bf16_layout(int64_t out, int64_t in) { return in % 2 == 0 && out % kPanel == 0; }

namespace {
// A pair-layout layer (PackedLinear, PackedLinearQ7) of shape (out, in) with its bias (null:
// zeros) and no weights yet; fails, naming `packer`, unless fits_bf16_layout.
template <typename Packed>
Packed pair_layout(const char* packer, const float* bias, int64_t out, int64_t in) {
  if (!fits_bf16_layout(out, in))
    throw std::invalid_argument(std::string("cpu_kernels::") + packer +
                                ": needs an even input width and an output width that is a multiple of 32");
  Packed p;
  p.in = in;
  p.out = out;
  p.bias.assign(size_t(out), 0.0f);
  if (bias) p.bias.assign(bias, bias + out);
  return p;
}
}  // namespace

PackedLinear pack_linear(const float* weight, const float* bias, int64_t out, int64_t in) {
  auto p = pair_layout<PackedLinear>("pack_linear", bias, out, in);
  p.panels.resize(size_t(in * out));
  const int64_t pairs = in / 2;
  for (int64_t panel = 0; panel < out / kPanel; ++panel)
    for (int64_t k = 0; k < in; ++k)
      for (int64_t c = 0; c < kPanel; ++c)
        p.panels[size_t(((panel * pairs + k / 2) * kPanel + c) * 2 + (k & 1))] =
            to_bf16(weight[(panel * kPanel + c) * in + k]);
  return p;
}

PackedLinearQ7 pack_linear_q7(const float* weight, const float* bias, int64_t out, int64_t in) {
  auto p = pair_layout<PackedLinearQ7>("pack_linear_q7", bias, out, in);
  p.scale.resize(size_t(out));
  p.offset.resize(size_t(out));
  std::vector<uint8_t> codes(size_t(out * in));
  for (int64_t o = 0; o < out; ++o) {
    const float* row = weight + o * in;
    const auto [lo, hi] = std::minmax_element(row, row + in);
    const float step = *hi > *lo ? (*hi - *lo) / 127.0f : 1.0f;
    for (int64_t k = 0; k < in; ++k)
      codes[size_t(o * in + k)] = uint8_t(std::clamp(std::lround((row[k] - *lo) / step), 0l, 127l));
    p.scale[size_t(o)] = step;
    p.offset[size_t(o)] = *lo - 128.0f * step;
  }
  // Byte j of a panel row (the pair k, k + 1): in 128-bit lane j / 16, the first 8 bytes are
  // words 8 (j / 16) + i of the low half's pair layout (columns 0-15, word = 2 column + k's
  // parity), the last 8 those of the high half (columns 16-31): what the byte interleave gives.
  p.panels.resize(size_t(in * out));
  const int64_t pairs = in / 2;
  for (int64_t panel = 0; panel < out / kPanel; ++panel)
    for (int64_t pair = 0; pair < pairs; ++pair)
      for (int64_t j = 0; j < 2 * kPanel; ++j) {
        const int64_t i = j % 16, word = 8 * (j / 16) + i % 8;
        const int64_t col = panel * kPanel + (i < 8 ? 0 : 16) + word / 2, k = 2 * pair + word % 2;
        p.panels[size_t((panel * pairs + pair) * 2 * kPanel + j)] = codes[size_t(col * in + k)];
      }
  return p;
}

std::shared_ptr<const PackedWeights> pack_linear_handle(const float* weight, const float* bias, int64_t out,
                                                        int64_t in) {
  auto p = std::make_shared<LinearHandle>();
  p->w = pack_linear_f32(weight, bias, out, in);
  return p;
}

namespace {
// Blocks of `shape` with each product packed by `pack` (pack_linear or pack_linear_f32).
template <typename Linear>
std::shared_ptr<const PackedWeights> pack_stack(const DitShape& shape, std::vector<DitBlockWeights> blocks,
                                                Linear (*pack)(const float*, const float*, int64_t,
                                                               int64_t)) {
  auto p = std::make_shared<StackHandle<BlockOf<Linear>>>();
  p->shape = shape;
  const int64_t W = shape.width, H = shape.hidden;
  for (DitBlockWeights& b : blocks)
    p->blocks.push_back({pack(b.qkv, b.qkv_bias, 3 * W, W), pack(b.proj, b.proj_bias, W, W),
                         pack(b.fc1, b.fc1_bias, H, W), pack(b.fc2, b.fc2_bias, W, H),
                         std::move(b.modulation)});
  return p;
}
}  // namespace

std::shared_ptr<const PackedWeights> pack_stack_f32(const DitShape& shape,
                                                    std::vector<DitBlockWeights> blocks) {
  return pack_stack(shape, std::move(blocks), pack_linear_f32);
}

PackedLinearF32 pack_linear_f32(const float* weight, const float* bias, int64_t out, int64_t in) {
  PackedLinearF32 p;
  p.in = in;
  p.out = out;
  p.bias.assign(size_t(out), 0.0f);
  if (bias) p.bias.assign(bias, bias + out);
  const int64_t panels = (out + kPanel - 1) / kPanel;
  p.panels.assign(size_t(panels * in * kPanel), 0.0f);
  for (int64_t o = 0; o < out; ++o)
    for (int64_t k = 0; k < in; ++k)
      p.panels[size_t(((o / kPanel) * in + k) * kPanel + o % kPanel)] = weight[o * in + k];
  return p;
}

#ifdef SAGE_CPU_KERNELS
namespace {

SAGE_BF16 inline __m512 exp_ps(__m512 x) {  // e^x, relative error ~1e-7 over float range
  x = _mm512_max_ps(_mm512_min_ps(x, _mm512_set1_ps(88.0f)), _mm512_set1_ps(-88.0f));
  const __m512 t = _mm512_mul_ps(x, _mm512_set1_ps(1.4426950408889634f));
  const __m512 n = _mm512_roundscale_ps(t, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  const __m512 f = _mm512_sub_ps(t, n);  // 2^f on [-0.5, 0.5] by Taylor series of e^(f ln 2)
  __m512 p = _mm512_set1_ps(1.5252733804059841e-05f);
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(1.5403530393381609e-04f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(1.3333558146428443e-03f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(9.6181291076284772e-03f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(5.5504108664821580e-02f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(2.4022650695910071e-01f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(6.9314718055994531e-01f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(1.0f));
  return _mm512_scalef_ps(p, n);
}

// GELU, tanh approximation: 0.5 v (1 + tanh(u)) = v / (1 + e^(-2u)), u = sqrt(2/pi)(v + 0.044715 v^3).
SAGE_BF16 inline __m512 gelu_tanh_ps(__m512 v) {
  const __m512 v3 = _mm512_mul_ps(_mm512_mul_ps(v, v), v);
  const __m512 u =
      _mm512_mul_ps(_mm512_set1_ps(0.7978845608028654f), _mm512_fmadd_ps(v3, _mm512_set1_ps(0.044715f), v));
  const __m512 e = exp_ps(_mm512_mul_ps(u, _mm512_set1_ps(-2.0f)));
  return _mm512_div_ps(v, _mm512_add_ps(_mm512_set1_ps(1.0f), e));
}

// Two float vectors (32 values, `lo` first) as bf16, round to nearest even.
SAGE_BF16 inline void store_bf16x32(uint16_t* dst, __m512 lo, __m512 hi) {
  _mm512_storeu_si512(dst, (__m512i)_mm512_cvtne2ps_pbh(hi, lo));
}

// Each weight layout's activations (what the products read: bf16 as uint16_t, or float32), its
// weight element, one step of its products (`kStepK` input columns of a panel, `kStepBytes` of
// its weights), and whether a column's result takes its scale and offset (kAffine: y = scale acc
// + offset sum(x) + bias; else y = acc + bias). The bf16 layouts give a step's weights as the
// pair dot product's two operands (columns 0-15 and 16-31).
template <typename L>
struct Layout;
template <>
struct Layout<PackedLinear> {
  using Activation = uint16_t;
  using Weight = uint16_t;
  static constexpr int64_t kStepK = 2, kStepBytes = 128;
  static constexpr bool kAffine = false;
  SAGE_BF16 static void pairs(const Weight* panel, int64_t step, __m512bh& b0, __m512bh& b1) {
    b0 = (__m512bh)_mm512_loadu_si512(panel + step * 2 * kPanel);
    b1 = (__m512bh)_mm512_loadu_si512(panel + step * 2 * kPanel + kPanel);
  }
};
template <>
struct Layout<PackedLinearQ7> {
  using Activation = uint16_t;
  using Weight = uint8_t;
  static constexpr int64_t kStepK = 2, kStepBytes = 64;
  static constexpr bool kAffine = true;
  SAGE_BF16 static void pairs(const Weight* panel, int64_t step, __m512bh& b0, __m512bh& b1) {
    const __m512i codes = _mm512_loadu_si512(panel + step * 2 * kPanel);
    const __m512i high = _mm512_set1_epi8(0x43);  // below it a code u is the bf16 number 128 + u
    b0 = (__m512bh)_mm512_unpacklo_epi8(codes, high);
    b1 = (__m512bh)_mm512_unpackhi_epi8(codes, high);
  }
};
template <>
struct Layout<PackedLinearF32> {
  using Activation = float;
  using Weight = float;
  static constexpr int64_t kStepK = 1, kStepBytes = 128;
  static constexpr bool kAffine = false;
};

SAGE_BF16 inline void store32(uint16_t* dst, __m512 lo, __m512 hi) { store_bf16x32(dst, lo, hi); }
SAGE_BF16 inline void store32(float* dst, __m512 lo, __m512 hi) {
  _mm512_storeu_ps(dst, lo);
  _mm512_storeu_ps(dst + 16, hi);
}
SAGE_BF16 inline void store16(uint16_t* dst, __m512 v) {
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(dst), (__m256i)_mm512_cvtneps_pbh(v));
}
SAGE_BF16 inline void store16(float* dst, __m512 v) { _mm512_storeu_ps(dst, v); }

enum class Epilogue { kStore, kAccumulate, kGelu, kGatedAdd };

template <typename T>
struct Output {
  float* f32 = nullptr;         // kStore, kAccumulate: the result; kGatedAdd: the residual stream
  T* act = nullptr;             // kGelu: the result, as activations
  int64_t ld = 0;               // row stride of the output, elements
  const float* gate = nullptr;  // kGatedAdd: (out)
};

// A panel's per-column terms of the epilogue from column `col`: its bias and, for a kAffine
// layout, its scale and offset, with `sums` the tile's rows' activation sums.
struct Columns {
  const float *bias, *scale = nullptr, *offset = nullptr, *sums = nullptr;
};

// Rows [row, row + R) of activations a (rows, in) times one weight panel, with the epilogue on
// the panel's `cols` valid columns (kGelu and kGatedAdd: all 32). Step s fetches the weights
// kPrefetchBytes ahead or, where `Then` (the last panel of a range), from s - `fetch` steps
// into `then` (what this worker reads next) once that runs past the end of the range; the other
// panels skip that choice (a few percent of a small model's time, whose weights stay in cache).
template <int R, Epilogue E, typename L, bool Then>
SAGE_BF16 void tile(const typename Layout<L>::Activation* a, int64_t in,
                    const typename Layout<L>::Weight* panel, int64_t fetch, const char* then,
                    const Columns& c, int64_t col, int cols, int64_t row,
                    const Output<typename Layout<L>::Activation>& out) {
  using T = typename Layout<L>::Activation;
  constexpr int64_t kStepBytes = Layout<L>::kStepBytes;
  __m512 acc0[R], acc1[R];
  for (int r = 0; r < R; ++r) acc0[r] = acc1[r] = _mm512_setzero_ps();
  // Each step reads kStepBytes of the panel; weights stream from memory once per pass, so fetch
  // ahead of the hardware prefetcher.
  const char* ahead = reinterpret_cast<const char*>(panel) + kPrefetchBytes;
  const auto prefetch = [&](int64_t step) {
    const char* next = !Then || step < fetch ? ahead + step * kStepBytes : then + (step - fetch) * kStepBytes;
    for (int64_t line = 0; line < kStepBytes; line += 64) _mm_prefetch(next + line, _MM_HINT_T0);
  };
  if constexpr (std::is_same_v<T, uint16_t>) {
    const int32_t* pairs = reinterpret_cast<const int32_t*>(a + row * in);
    const int64_t row_pairs = in / 2;
    for (int64_t p = 0; p < row_pairs; ++p) {
      prefetch(p);
      __m512bh b0, b1;
      Layout<L>::pairs(panel, p, b0, b1);
      for (int r = 0; r < R; ++r) {
        const __m512bh x = (__m512bh)_mm512_set1_epi32(pairs[r * row_pairs + p]);
        acc0[r] = _mm512_dpbf16_ps(acc0[r], x, b0);
        acc1[r] = _mm512_dpbf16_ps(acc1[r], x, b1);
      }
    }
  } else {
    const float* x = a + row * in;
    for (int64_t k = 0; k < in; ++k) {
      prefetch(k);
      const __m512 b0 = _mm512_loadu_ps(panel + k * kPanel);
      const __m512 b1 = _mm512_loadu_ps(panel + k * kPanel + 16);
      for (int r = 0; r < R; ++r) {
        const __m512 v = _mm512_set1_ps(x[r * in + k]);
        acc0[r] = _mm512_fmadd_ps(v, b0, acc0[r]);
        acc1[r] = _mm512_fmadd_ps(v, b1, acc1[r]);
      }
    }
  }
  const __mmask16 m0 = cols >= 16 ? __mmask16(0xffff) : __mmask16((1u << cols) - 1);
  const __mmask16 m1 = cols >= 32   ? __mmask16(0xffff)
                       : cols <= 16 ? __mmask16(0)
                                    : __mmask16((1u << (cols - 16)) - 1);
  const __m512 bias0 = _mm512_maskz_loadu_ps(m0, c.bias);
  const __m512 bias1 = _mm512_maskz_loadu_ps(m1, c.bias + 16);
  for (int r = 0; r < R; ++r) {
    __m512 v0, v1;
    if constexpr (Layout<L>::kAffine) {
      const __m512 sum = _mm512_set1_ps(c.sums[r]);
      v0 = _mm512_fmadd_ps(acc0[r], _mm512_maskz_loadu_ps(m0, c.scale),
                           _mm512_fmadd_ps(sum, _mm512_maskz_loadu_ps(m0, c.offset), bias0));
      v1 = _mm512_fmadd_ps(acc1[r], _mm512_maskz_loadu_ps(m1, c.scale + 16),
                           _mm512_fmadd_ps(sum, _mm512_maskz_loadu_ps(m1, c.offset + 16), bias1));
    } else {
      v0 = _mm512_add_ps(acc0[r], bias0);
      v1 = _mm512_add_ps(acc1[r], bias1);
    }
    const int64_t at = (row + r) * out.ld + col;
    if constexpr (E == Epilogue::kStore || E == Epilogue::kAccumulate) {
      float* y = out.f32 + at;
      if constexpr (E == Epilogue::kAccumulate) {
        v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, y));
        v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, y + 16));
      }
      _mm512_mask_storeu_ps(y, m0, v0);
      _mm512_mask_storeu_ps(y + 16, m1, v1);
    } else if constexpr (E == Epilogue::kGelu) {
      store32(out.act + at, gelu_tanh_ps(v0), gelu_tanh_ps(v1));
    } else {
      float* x = out.f32 + at;
      _mm512_storeu_ps(x, _mm512_fmadd_ps(v0, _mm512_loadu_ps(out.gate + col), _mm512_loadu_ps(x)));
      _mm512_storeu_ps(x + 16,
                       _mm512_fmadd_ps(v1, _mm512_loadu_ps(out.gate + col + 16), _mm512_loadu_ps(x + 16)));
    }
  }
}

template <Epilogue E, typename L, bool Then, int R = kTileRows>
SAGE_BF16 void tile_rows(int rows, const typename Layout<L>::Activation* a, int64_t in,
                         const typename Layout<L>::Weight* panel, int64_t fetch, const char* then,
                         const Columns& c, int64_t col, int cols, int64_t row,
                         const Output<typename Layout<L>::Activation>& out) {
  if constexpr (R > 1) {
    if (rows < R)
      return tile_rows<E, L, Then, R - 1>(rows, a, in, panel, fetch, then, c, col, cols, row, out);
  }
  tile<R, E, L, Then>(a, in, panel, fetch, then, c, col, cols, row, out);
}

// sums[r] = the sum of bf16 row r of a (rows, in), in float32 as the pair dot product adds.
SAGE_BF16 void row_sums(const uint16_t* a, int64_t rows, int64_t in, float* sums) {
  const __m512bh ones = (__m512bh)_mm512_set1_epi16(0x3f80);
  for (int64_t r = 0; r < rows; ++r) {
    __m512 acc = _mm512_setzero_ps();
    for (int64_t k = 0; k < in; k += 32) {
      const __mmask32 m = in - k >= 32 ? ~__mmask32(0) : __mmask32((1u << (in - k)) - 1);
      acc = _mm512_dpbf16_ps(acc, (__m512bh)_mm512_maskz_loadu_epi16(m, a + r * in + k), ones);
    }
    sums[r] = _mm512_reduce_add_ps(acc);
  }
}

// Output panels `panels` of a (rows, in) times w, every row; out points at row 0. The fetches
// ahead run on into panel `then` of w, the one read next.
template <Epilogue E, typename L>
SAGE_BF16 void product(const typename Layout<L>::Activation* a, int64_t rows, const L& w,
                       const Output<typename Layout<L>::Activation>& out, stack::Panels panels,
                       int64_t then) {
  constexpr bool kAffine = Layout<L>::kAffine;
  const int64_t panel_size = w.in * kPanel, steps = w.in / Layout<L>::kStepK;
  const int64_t fetch_steps = kPrefetchBytes / Layout<L>::kStepBytes;
  const char* next = reinterpret_cast<const char*>(w.panels.data() + then * panel_size);
  float sums[kRowBlock];
  for (int64_t block = 0; block < rows; block += kRowBlock) {
    const int64_t block_end = std::min(rows, block + kRowBlock);
    if constexpr (kAffine) row_sums(a + block * w.in, block_end - block, w.in, sums);
    for (int64_t p = panels.first; p < panels.last; ++p) {
      const int cols = int(std::min<int64_t>(kPanel, w.out - p * kPanel));
      const int64_t fetch = (panels.last - p) * steps - fetch_steps;
      for (int64_t row = block; row < block_end; row += kTileRows) {
        const int tile_rows_here = int(std::min<int64_t>(kTileRows, block_end - row));
        const auto* panel = w.panels.data() + p * panel_size;
        Columns c{w.bias.data() + p * kPanel};
        if constexpr (kAffine)
          c = {c.bias, w.scale.data() + p * kPanel, w.offset.data() + p * kPanel, sums + (row - block)};
        if (fetch < steps) {
          tile_rows<E, L, true>(tile_rows_here, a, w.in, panel, fetch, next, c, p * kPanel, cols, row, out);
        } else {
          tile_rows<E, L, false>(tile_rows_here, a, w.in, panel, fetch, next, c, p * kPanel, cols, row, out);
        }
      }
    }
  }
}

SAGE_BF16 inline float reduce_add(__m512 v) { return _mm512_reduce_add_ps(v); }

// h = LayerNorm(x) * scale + shift (eps 1e-6, no affine of its own), one row.
template <typename T>
SAGE_BF16 void norm_modulate(const float* x, int64_t width, const float* shift, const float* scale, T* h) {
  __m512 sum = _mm512_setzero_ps();
  for (int64_t i = 0; i < width; i += 16) sum = _mm512_add_ps(sum, _mm512_loadu_ps(x + i));
  const float mean = reduce_add(sum) / float(width);
  const __m512 m = _mm512_set1_ps(mean);
  __m512 sq = _mm512_setzero_ps();
  for (int64_t i = 0; i < width; i += 16) {
    const __m512 d = _mm512_sub_ps(_mm512_loadu_ps(x + i), m);
    sq = _mm512_fmadd_ps(d, d, sq);
  }
  const __m512 rstd = _mm512_set1_ps(1.0f / std::sqrt(reduce_add(sq) / float(width) + 1e-6f));
  for (int64_t i = 0; i < width; i += 32) {
    __m512 v[2];
    for (int j = 0; j < 2; ++j) {
      const __m512 n = _mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(x + i + 16 * j), m), rstd);
      v[j] = _mm512_fmadd_ps(n, _mm512_loadu_ps(scale + i + 16 * j), _mm512_loadu_ps(shift + i + 16 * j));
    }
    store32(h + i, v[0], v[1]);
  }
}

// Softmax attention of one (window, head): q (pre-scaled), k, v rows of qkv (stride 3 W), the
// result into y (stride W). `scores` holds tokens floats.
template <typename T>
SAGE_BF16 void attend(const float* qkv, int64_t tokens, int64_t width, int64_t head_size, T* y,
                      float* scores) {
  const int64_t stride = 3 * width;
  for (int64_t i = 0; i < tokens; ++i) {
    const float* q = qkv + i * stride;
    float top = -1e30f;
    for (int64_t j = 0; j < tokens; ++j) {
      const float* k = qkv + j * stride + width;
      __m512 dot = _mm512_setzero_ps();
      for (int64_t d = 0; d < head_size; d += 16)
        dot = _mm512_fmadd_ps(_mm512_loadu_ps(q + d), _mm512_loadu_ps(k + d), dot);
      scores[j] = reduce_add(dot);
      top = std::max(top, scores[j]);
    }
    float total = 0;
    for (int64_t j = 0; j < tokens; j += 16) {
      const __mmask16 mask = tokens - j >= 16 ? __mmask16(0xffff) : __mmask16((1u << (tokens - j)) - 1);
      __m512 e = exp_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(mask, scores + j), _mm512_set1_ps(top)));
      e = _mm512_maskz_mov_ps(mask, e);
      _mm512_mask_storeu_ps(scores + j, mask, e);
      total += reduce_add(e);
    }
    const __m512 inv = _mm512_set1_ps(1.0f / total);
    for (int64_t d = 0; d < head_size; d += 16) {
      __m512 acc = _mm512_setzero_ps();
      for (int64_t j = 0; j < tokens; ++j)
        acc = _mm512_fmadd_ps(_mm512_set1_ps(scores[j]), _mm512_loadu_ps(qkv + j * stride + 2 * width + d),
                              acc);
      store16(y + i * width + d, _mm512_mul_ps(acc, inv));
    }
  }
}

// The phases of stack::run on weights L (PackedLinear, PackedLinearQ7 or PackedLinearF32).
template <typename L>
struct Kernels {
  using Linear = L;
  using Activation = typename Layout<L>::Activation;
  using T = Activation;
  SAGE_BF16 static void modulate(const float* x, int64_t width, const float* shift, const float* scale,
                                 T* h) {
    norm_modulate(x, width, shift, scale, h);
  }
  SAGE_BF16 static void store(const T* a, int64_t rows, const Linear& w, float* y, int64_t ld,
                              stack::Panels panels, int64_t then) {
    product<Epilogue::kStore, L>(a, rows, w, {y, nullptr, ld, nullptr}, panels, then);
  }
  SAGE_BF16 static void gated_add(const T* a, int64_t rows, const Linear& w, float* x, int64_t ld,
                                  const float* gate, stack::Panels panels) {
    product<Epilogue::kGatedAdd, L>(a, rows, w, {x, nullptr, ld, gate}, panels, panels.last);
  }
  SAGE_BF16 static void gelu(const T* a, int64_t rows, const Linear& w, T* y, int64_t ld,
                             stack::Panels panels) {
    product<Epilogue::kGelu, L>(a, rows, w, {nullptr, y, ld, nullptr}, panels, panels.last);
  }
  SAGE_BF16 static void attend(const float* qkv, int64_t tokens, int64_t width, int64_t head_size, T* y,
                               float* scores) {
    cpu_kernels::attend(qkv, tokens, width, head_size, y, scores);
  }
};

}  // namespace

bool bf16_available() { return __builtin_cpu_supports("avx512bf16"); }
bool float32_available() { return __builtin_cpu_supports("avx512f"); }

namespace {
// y = a W^T + b (or y += ... when `accumulate`) over every output panel of w, a in the
// products' activations. As the DiT stack's products: one contiguous stream of panels per
// thread.
template <typename L>
void linear_rows(const typename Layout<L>::Activation* a, int64_t rows, const L& w, float* y, bool accumulate,
                 int threads) {
  const Output<typename Layout<L>::Activation> out{y, nullptr, w.out, nullptr};
  thread_local std::vector<stack::Panels> ranges;
  stack::split((w.out + kPanel - 1) / kPanel, std::max(threads, 1), ranges);
  const stack::Panels* range = ranges.data();
  worker_pool().parallel_for(int64_t(ranges.size()), threads, [&](int64_t part, int) {
    if (accumulate) {
      product<Epilogue::kAccumulate, L>(a, rows, w, out, range[part], range[part].last);
    } else {
      product<Epilogue::kStore, L>(a, rows, w, out, range[part], range[part].last);
    }
  });
}
}  // namespace

void linear_f32(const float* x, int64_t rows, const PackedLinearF32& w, float* y, bool accumulate,
                int threads) {
  linear_rows(x, rows, w, y, accumulate, threads);
}

namespace {
// The bf16 layouts' products: the activations rounded to bf16 once, on the caller (a few
// thousand values at one window).
template <typename L>
void linear_rounded(const float* x, int64_t rows, const L& w, float* y, bool accumulate, int threads) {
  thread_local std::vector<uint16_t> rounded;
  rounded.resize(size_t(rows * w.in));
  for (size_t i = 0; i < rounded.size(); ++i) rounded[i] = to_bf16(x[i]);
  linear_rows(rounded.data(), rows, w, y, accumulate, threads);
}
}  // namespace

void linear_bf16(const float* x, int64_t rows, const PackedLinear& w, float* y, bool accumulate,
                 int threads) {
  linear_rounded(x, rows, w, y, accumulate, threads);
}

void linear_q7(const float* x, int64_t rows, const PackedLinearQ7& w, float* y, bool accumulate,
               int threads) {
  linear_rounded(x, rows, w, y, accumulate, threads);
}

bool supports(int64_t width, int64_t heads, int64_t hidden, bool bf16) {
  return (bf16 ? bf16_available() : float32_available()) && heads > 0 && width % kPanel == 0 &&
         hidden % kPanel == 0 && width % heads == 0 && (width / heads) % 16 == 0;
}

void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<Block>& blocks, size_t step, int threads) {
  stack::run<Kernels<PackedLinear>>(x, batch, tokens, width, heads, blocks, step, threads);
}

void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<BlockQ7>& blocks, size_t step, int threads) {
  stack::run<Kernels<PackedLinearQ7>>(x, batch, tokens, width, heads, blocks, step, threads);
}

void run_blocks(float* x, int64_t batch, int64_t tokens, int64_t width, int64_t heads,
                const std::vector<BlockF32>& blocks, size_t step, int threads) {
  stack::run<Kernels<PackedLinearF32>>(x, batch, tokens, width, heads, blocks, step, threads);
}

#else  // no kernel in this build: the generic backend runs instead

bool bf16_available() { return false; }
bool float32_available() { return false; }
bool supports(int64_t, int64_t, int64_t, bool) { return false; }
void linear_f32(const float*, int64_t, const PackedLinearF32&, float*, bool, int) {
  throw std::logic_error("cpu_kernels::linear_f32: not built for this CPU");
}
void linear_bf16(const float*, int64_t, const PackedLinear&, float*, bool, int) {
  throw std::logic_error("cpu_kernels::linear_bf16: not built for this CPU");
}
void linear_q7(const float*, int64_t, const PackedLinearQ7&, float*, bool, int) {
  throw std::logic_error("cpu_kernels::linear_q7: not built for this CPU");
}
void run_blocks(float*, int64_t, int64_t, int64_t, int64_t, const std::vector<Block>&, size_t, int) {
  throw std::logic_error("cpu_kernels::run_blocks: not built for this CPU");
}
void run_blocks(float*, int64_t, int64_t, int64_t, int64_t, const std::vector<BlockF32>&, size_t, int) {
  throw std::logic_error("cpu_kernels::run_blocks: not built for this CPU");
}
void run_blocks(float*, int64_t, int64_t, int64_t, int64_t, const std::vector<BlockQ7>&, size_t, int) {
  throw std::logic_error("cpu_kernels::run_blocks: not built for this CPU");
}

#endif

namespace {

void linear_avx512(const PackedWeights& w, const float* x, int64_t rows, float* y, bool accumulate,
                   int threads) {
  linear_f32(x, rows, static_cast<const LinearHandle&>(w).w, y, accumulate, threads);
}

// avx512-bf16's layers (and avx512-q7's outside the DiT stack): bf16 products where the pair
// layout takes the shape (an even input width, whole panels of outputs), float32
// (LinearHandle) elsewhere.
struct LinearBf16Handle final : PackedWeights {
  PackedLinear w;
};

std::shared_ptr<const PackedWeights> pack_linear_bf16_handle(const float* weight, const float* bias,
                                                             int64_t out, int64_t in) {
  if (!fits_bf16_layout(out, in)) return pack_linear_handle(weight, bias, out, in);
  auto p = std::make_shared<LinearBf16Handle>();
  p->w = pack_linear(weight, bias, out, in);
  return p;
}

void linear_avx512_bf16(const PackedWeights& w, const float* x, int64_t rows, float* y, bool accumulate,
                        int threads) {
  if (const auto* h = dynamic_cast<const LinearBf16Handle*>(&w))
    return linear_bf16(x, rows, h->w, y, accumulate, threads);
  linear_avx512(w, x, rows, y, accumulate, threads);
}

bool stack_supports_f32(const DitShape& s) { return supports(s.width, s.heads, s.hidden, false); }
bool stack_supports_bf16(const DitShape& s) { return supports(s.width, s.heads, s.hidden, true); }

std::shared_ptr<const PackedWeights> pack_stack_bf16(const DitShape& shape,
                                                     std::vector<DitBlockWeights> blocks) {
  return pack_stack(shape, std::move(blocks), pack_linear);
}

std::shared_ptr<const PackedWeights> pack_stack_q7(const DitShape& shape,
                                                   std::vector<DitBlockWeights> blocks) {
  return pack_stack(shape, std::move(blocks), pack_linear_q7);
}

template <typename B>
void run_stack(const PackedWeights& packed, float* x, int64_t batch, int64_t tokens, size_t step,
               int threads) {
  const auto& s = static_cast<const StackHandle<B>&>(packed);
  run_blocks(x, batch, tokens, s.shape.width, s.shape.heads, s.blocks, step, threads);
}

}  // namespace

}  // namespace sage::engine::cpu_kernels

namespace sage::engine {

const BackendTable& avx512_backend() {
  namespace ck = cpu_kernels;
  static const BackendTable table{Backend::Avx512,
                                  "avx512",
                                  2,
                                  "AVX-512",
                                  ck::float32_available,
                                  ck::pack_linear_handle,
                                  ck::linear_avx512,
                                  ck::stack_supports_f32,
                                  ck::pack_stack_f32,
                                  ck::run_stack<ck::BlockF32>};
  return table;
}

// bf16 products in the DiT's fused blocks and in every other layer the pair layout takes (the
// decoder's, the refiner's, the diffusion models' projections): at one window each layer's
// weights stream from memory, and bf16 halves the bytes.
const BackendTable& avx512_bf16_backend() {
  namespace ck = cpu_kernels;
  static const BackendTable table{
      Backend::Avx512Bf16,     "avx512-bf16",           3,
      "AVX512-BF16",           ck::bf16_available,      ck::pack_linear_bf16_handle,
      ck::linear_avx512_bf16,  ck::stack_supports_bf16, ck::pack_stack_bf16,
      ck::run_stack<ck::Block>};
  return table;
}

// avx512-bf16 with the DiT stack on 7-bit weights (PackedLinearQ7): half the bytes that stream
// from memory at one window (most of the released preset's). The other layers
// stay bf16: on 7-bit weights the shipped model's smaller ones moved a wrist by 14 cm on a
// synthetic input where bf16 moves it by 0.7. Chosen by name, never by "auto".
const BackendTable& avx512_q7_backend() {
  namespace ck = cpu_kernels;
  static const BackendTable table{Backend::Avx512Q7,
                                  "avx512-q7",
                                  6,
                                  "AVX512-BF16",
                                  ck::bf16_available,
                                  ck::pack_linear_bf16_handle,
                                  ck::linear_avx512_bf16,
                                  ck::stack_supports_bf16,
                                  ck::pack_stack_q7,
                                  ck::run_stack<ck::BlockQ7>,
                                  /*exact=*/false};
  return table;
}

}  // namespace sage::engine
