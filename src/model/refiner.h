#pragma once
// The refiner (SAGE.md section 6): GRU `refine_net` and Linear `linear`; the output is the input
// plus the predicted residual. The hidden state carries over for streaming.
#include <torch/torch.h>

#include "engine/config.h"

namespace sage::model {

struct RefinerOutput {
  torch::Tensor refined;  // (B, T, 132) = input + linear(gru(input))
  torch::Tensor hidden;   // (layers, B, hidden)
};

class RefinerImpl : public torch::nn::Module {
 public:
  RefinerImpl(int64_t motion_dim, const engine::RefinerConfig& config);
  // x (B, T, 132); `hidden` undefined starts from zeros.
  RefinerOutput forward(const torch::Tensor& x, const torch::Tensor& hidden = {});
  // Its residual layer set to zero: the refiner then passes its input through unchanged.
  void start_as_identity();

 private:
  torch::nn::GRU refine_net{nullptr};
  torch::nn::Linear linear{nullptr};
};
TORCH_MODULE(Refiner);

}  // namespace sage::model
