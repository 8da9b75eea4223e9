#include "engine/ops.h"

#include <algorithm>
#include <cmath>
#include <memory>

#include "engine/worker_pool.h"

namespace sage::engine {

namespace {
struct ScratchPool {
  std::vector<std::unique_ptr<std::vector<float>>> buffers;  // stable addresses
  size_t used = 0;
};
thread_local ScratchPool scratch_pool;
}  // namespace

ScratchScope::ScratchScope() : start_(scratch_pool.used) {}
ScratchScope::~ScratchScope() { scratch_pool.used = start_; }

std::vector<float>& ScratchScope::next() {
  ScratchPool& pool = scratch_pool;
  if (pool.used == pool.buffers.size()) pool.buffers.push_back(std::make_unique<std::vector<float>>());
  return *pool.buffers[pool.used++];
}

std::vector<float>& ScratchScope::zeros(size_t n) {
  std::vector<float>& v = next();
  v.assign(n, 0.0f);
  return v;
}

std::vector<float>& ScratchScope::copy(const float* first, const float* last) {
  std::vector<float>& v = next();
  v.assign(first, last);
  return v;
}

namespace {

constexpr int64_t kColumns = 64;  // output columns per tile: a few vector registers wide
constexpr int64_t kRows = 8;      // rows per tile

// One tile of the generic product: rows [r0, r0 + nr) x columns [c0, c0 + nc).
void generic_tile(const float* x, int64_t in, const float* wt, int64_t out, const float* bias, float* y,
                  bool accumulate, int64_t r0, int64_t nr, int64_t c0, int64_t nc) {
  float acc[kRows][kColumns];
  for (int64_t r = 0; r < nr; ++r)
    for (int64_t c = 0; c < nc; ++c)
      acc[r][c] = bias[c0 + c] + (accumulate ? y[(r0 + r) * out + c0 + c] : 0.0f);
  for (int64_t k = 0; k < in; ++k) {
    const float* w = wt + k * out + c0;
    for (int64_t r = 0; r < nr; ++r) {
      const float xv = x[(r0 + r) * in + k];
      for (int64_t c = 0; c < nc; ++c) acc[r][c] += xv * w[c];
    }
  }
  for (int64_t r = 0; r < nr; ++r) std::copy(acc[r], acc[r] + nc, y + (r0 + r) * out + c0);
}

// The generic layout: W^T (in, out) and the bias, zeros without one.
struct Transposed final : PackedWeights {
  int64_t in = 0, out = 0;
  std::vector<float> weight_t, bias;
};

std::shared_ptr<const PackedWeights> pack_transposed(const float* weight, const float* bias, int64_t out,
                                                     int64_t in) {
  auto p = std::make_shared<Transposed>();
  p->in = in;
  p->out = out;
  p->bias.assign(size_t(out), 0.0f);
  if (bias) p->bias.assign(bias, bias + out);
  p->weight_t.resize(size_t(in * out));
  for (int64_t o = 0; o < out; ++o)
    for (int64_t k = 0; k < in; ++k) p->weight_t[size_t(k * out + o)] = weight[o * in + k];
  return p;
}

void generic_linear(const PackedWeights& packed, const float* x, int64_t rows, float* y, bool accumulate,
                    int threads) {
  const auto& w = static_cast<const Transposed&>(packed);
  const int64_t row_tiles = (rows + kRows - 1) / kRows, column_tiles = (w.out + kColumns - 1) / kColumns;
  const int64_t tiles = row_tiles * column_tiles;
  // Threads only where the product is worth waking them for.
  const bool parallel = threads > 1 && rows * w.in * w.out >= (1 << 16);
  worker_pool().parallel_for(parallel ? tiles : 1, threads, [&](int64_t part, int) {
    const auto [first, last] = share(tiles, part, parallel ? tiles : 1);
    for (int64_t t = first; t < last; ++t) {
      const int64_t r0 = (t % row_tiles) * kRows, c0 = (t / row_tiles) * kColumns;
      generic_tile(x, w.in, w.weight_t.data(), w.out, w.bias.data(), y, accumulate, r0,
                   std::min(kRows, rows - r0), c0, std::min(kColumns, w.out - c0));
    }
  });
}

bool always() { return true; }

}  // namespace

const BackendTable& generic_backend() {
  static const BackendTable table{Backend::Generic, "generic",      1,       "nothing", always,
                                  pack_transposed,  generic_linear, nullptr, nullptr,   nullptr};
  return table;
}

Linear::Linear(const float* weight, const float* bias, int64_t out, int64_t in, Backend backend)
    : in_(in), out_(out) {
  const BackendTable& table = backend_table(backend).linear ? backend_table(backend) : generic_backend();
  run_ = table.linear;
  packed_ = table.pack_linear(weight, bias, out, in);
}

void layer_norm(const float* x, int64_t rows, int64_t width, const float* gamma, const float* beta, float eps,
                float* y) {
  for (int64_t r = 0; r < rows; ++r) {
    const float* in = x + r * width;
    float* out = y + r * width;
    float mean = 0;
    for (int64_t i = 0; i < width; ++i) mean += in[i];
    mean /= float(width);
    float var = 0;
    for (int64_t i = 0; i < width; ++i) var += (in[i] - mean) * (in[i] - mean);
    const float inv = 1.0f / std::sqrt(var / float(width) + eps);
    for (int64_t i = 0; i < width; ++i) {
      float v = (in[i] - mean) * inv;
      if (gamma) v *= gamma[i];
      if (beta) v += beta[i];
      out[i] = v;
    }
  }
}

void gelu_tanh(float* x, int64_t n) {
  const float k = std::sqrt(2.0f / float(M_PI));
  for (int64_t i = 0; i < n; ++i) {
    const float v = x[i];
    x[i] = 0.5f * v * (1.0f + std::tanh(k * (v + 0.044715f * v * v * v)));
  }
}

void gelu_erf(float* x, int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = 0.5f * x[i] * (1.0f + std::erf(x[i] * float(M_SQRT1_2)));
}

void relu(float* x, int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = std::max(x[i], 0.0f);
}

void silu(float* x, int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = x[i] / (1.0f + std::exp(-x[i]));
}

void mix_tokens(const float* w, const float* b, int64_t out_tokens, int64_t in_tokens, const float* x,
                int64_t batch, int64_t width, float* y) {
  for (int64_t item = 0; item < batch; ++item) {
    const float* in = x + item * in_tokens * width;
    float* out = y + item * out_tokens * width;
    for (int64_t o = 0; o < out_tokens; ++o) {
      float* row = out + o * width;
      std::fill(row, row + width, b[o]);
      for (int64_t i = 0; i < in_tokens; ++i) {
        const float wi = w[o * in_tokens + i];
        const float* src = in + i * width;
        for (int64_t c = 0; c < width; ++c) row[c] += wi * src[c];
      }
    }
  }
}

void attention(const float* qkv, int64_t batch, int64_t tokens, int64_t width, int64_t heads, float* y) {
  const int64_t hd = width / heads, stride = 3 * width;
  ScratchScope scratch;
  std::vector<float>& scores = scratch.zeros(static_cast<size_t>(tokens));
  for (int64_t item = 0; item < batch; ++item) {
    const float* base = qkv + item * tokens * stride;
    for (int64_t h = 0; h < heads; ++h) {
      for (int64_t i = 0; i < tokens; ++i) {
        const float* q = base + i * stride + h * hd;
        float top = -INFINITY;
        for (int64_t j = 0; j < tokens; ++j) {
          const float* k = base + j * stride + width + h * hd;
          float s = 0;
          for (int64_t c = 0; c < hd; ++c) s += q[c] * k[c];
          scores[size_t(j)] = s;
          top = std::max(top, s);
        }
        float sum = 0;
        for (int64_t j = 0; j < tokens; ++j) sum += scores[size_t(j)] = std::exp(scores[size_t(j)] - top);
        float* out = y + (item * tokens + i) * width + h * hd;
        std::fill(out, out + hd, 0.0f);
        for (int64_t j = 0; j < tokens; ++j) {
          const float a = scores[size_t(j)] / sum;
          const float* v = base + j * stride + 2 * width + h * hd;
          for (int64_t c = 0; c < hd; ++c) out[c] += a * v[c];
        }
      }
    }
  }
}

}  // namespace sage::engine
