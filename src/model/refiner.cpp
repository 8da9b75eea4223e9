#include "model/refiner.h"

#include "model/gru.h"

namespace sage::model {

namespace nn = torch::nn;

RefinerImpl::RefinerImpl(int64_t motion_dim, const engine::RefinerConfig& config) {
  refine_net = register_module(
      "refine_net",
      nn::GRU(nn::GRUOptions(motion_dim, config.hidden).num_layers(config.layers).batch_first(true)));
  linear = register_module("linear", nn::Linear(config.hidden, motion_dim));
}

RefinerOutput RefinerImpl::forward(const torch::Tensor& x, const torch::Tensor& hidden) {
  if (gru_forward_supports(x)) {
    auto [features, next] = gru_forward(*refine_net, x, hidden);
    return {x + linear(features), next};
  }
  auto [features, next] = refine_net(x, hidden);
  return {x + linear(features), next};
}

void RefinerImpl::start_as_identity() {
  torch::NoGradGuard no_grad;
  linear->weight.zero_();
  linear->bias.zero_();
}

}  // namespace sage::model
