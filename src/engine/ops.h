#pragma once
// The engine's operations on row-major float32 buffers, shared by every network and backend.
// Shapes are given in each declaration; "rows" are the flattened leading dimensions.
#include <cstdint>
#include <memory>
#include <vector>

#include "engine/backend.h"

namespace sage::engine {

// Working buffers of the calling thread, reused from call to call: a network's forward takes
// them while its scope lives and gives them back when it ends (scopes nest as calls do), so once
// every shape has been seen a stream's push allocates nothing and a game's frame never waits on
// the heap. Buffers stay valid until their scope ends.
class ScratchScope {
 public:
  ScratchScope();
  ~ScratchScope();
  ScratchScope(const ScratchScope&) = delete;
  ScratchScope& operator=(const ScratchScope&) = delete;
  std::vector<float>& zeros(size_t n);                              // n floats, zero
  std::vector<float>& copy(const float* first, const float* last);  // a copy of [first, last)

 private:
  std::vector<float>& next();
  size_t start_;
};

// A linear layer y = x W^T + b packed once by its backend (BackendTable::pack_linear), in that
// backend's layout.
class Linear {
 public:
  Linear() = default;
  // weight (out, in) row-major; bias (out) or null.
  Linear(const float* weight, const float* bias, int64_t out, int64_t in, Backend backend);
  // y (rows, out) = x (rows, in) W^T + b, or y += x W^T + b when `accumulate`.
  void apply(const float* x, int64_t rows, float* y, bool accumulate, int threads) const {
    run_(*packed_, x, rows, y, accumulate, threads);
  }
  int64_t in() const { return in_; }
  int64_t out() const { return out_; }

 private:
  int64_t in_ = 0, out_ = 0;
  decltype(BackendTable::linear) run_ = nullptr;
  std::shared_ptr<const PackedWeights> packed_;
};

// y (rows, width) = (x - mean) / sqrt(var + eps) * gamma + beta; gamma/beta null for none.
// y may be x.
void layer_norm(const float* x, int64_t rows, int64_t width, const float* gamma, const float* beta, float eps,
                float* y);
void gelu_tanh(float* x, int64_t n);  // 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))
void gelu_erf(float* x, int64_t n);   // 0.5 x (1 + erf(x / sqrt 2))
void relu(float* x, int64_t n);
void silu(float* x, int64_t n);  // x sigmoid(x)

// A kernel-1 convolution whose channels are tokens: for each of `batch` items,
// y (out_tokens, width) = W (out_tokens, in_tokens) x (in_tokens, width) + b (out_tokens).
void mix_tokens(const float* w, const float* b, int64_t out_tokens, int64_t in_tokens, const float* x,
                int64_t batch, int64_t width, float* y);

// Multi-head self-attention of each item's tokens: qkv (batch * tokens, 3 width) holds queries
// (already scaled by head_size^-1/2), keys and values, each split into `heads`;
// y (batch * tokens, width).
void attention(const float* qkv, int64_t batch, int64_t tokens, int64_t width, int64_t heads, float* y);

}  // namespace sage::engine
