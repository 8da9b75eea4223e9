// The refiner's GRU (model/gru.h) against LibTorch's own GRU module: outputs, final states and
// every gradient, with and without a starting state, under bf16 autocast too.
#include <gtest/gtest.h>

#include <ATen/autocast_mode.h>

#include "model/gru.h"
#include "model_test_util.h"
#include "sage/error.h"

namespace {

using sage::test::max_abs_diff;

struct Grads {
  torch::Tensor out, hidden, dx, dh0;
  std::vector<torch::Tensor> dparams;
};

// Runs `forward` on fresh copies of x and h0 and backpropagates a loss on both outputs.
template <class Forward>
Grads run(torch::nn::GRU& gru, const torch::Tensor& x, const torch::Tensor& h0, Forward forward) {
  for (auto& p : gru->parameters()) p.mutable_grad() = torch::Tensor();
  torch::Tensor xi = x.clone().requires_grad_(), hi;
  if (h0.defined()) hi = h0.clone().requires_grad_();
  auto [out, hidden] = forward(xi, hi);
  // Weights on both outputs so that every path carries a distinct gradient.
  torch::Tensor loss = (out * torch::linspace(-1, 2, out.size(-1))).pow(2).sum() + (hidden * 0.7).sin().sum();
  loss.backward();
  Grads g{out.detach(), hidden.detach(), xi.grad(), hi.defined() ? hi.grad() : torch::Tensor(), {}};
  for (auto& p : gru->parameters()) g.dparams.push_back(p.grad().clone());
  return g;
}

void expect_same(const Grads& mine, const Grads& module, double tolerance) {
  EXPECT_LE(max_abs_diff(mine.out, module.out), tolerance);
  EXPECT_LE(max_abs_diff(mine.hidden, module.hidden), tolerance);
  EXPECT_LE(max_abs_diff(mine.dx, module.dx), tolerance);
  ASSERT_EQ(mine.dh0.defined(), module.dh0.defined());
  if (mine.dh0.defined()) {
    EXPECT_LE(max_abs_diff(mine.dh0, module.dh0), tolerance);
  }
  ASSERT_EQ(mine.dparams.size(), module.dparams.size());
  for (size_t i = 0; i < mine.dparams.size(); ++i)
    EXPECT_LE(max_abs_diff(mine.dparams[i], module.dparams[i]), tolerance) << "parameter " << i;
}

TEST(Gru, OutputsAndGradientsEqualTheModule) {
  torch::manual_seed(11);
  torch::nn::GRU gru(torch::nn::GRUOptions(6, 5).num_layers(2).batch_first(true));
  const torch::Tensor x = torch::randn({3, 9, 6});
  for (bool with_state : {false, true}) {
    SCOPED_TRACE(with_state ? "given h0" : "zero h0");
    const torch::Tensor h0 = with_state ? torch::randn({2, 3, 5}) : torch::Tensor();
    Grads module =
        run(gru, x, h0, [&](const torch::Tensor& a, const torch::Tensor& b) { return gru->forward(a, b); });
    Grads mine = run(gru, x, h0, [&](const torch::Tensor& a, const torch::Tensor& b) {
      return sage::model::gru_forward(*gru, a, b);
    });
    expect_same(mine, module, 1e-5);
    EXPECT_GT(mine.dparams[1].abs().max().item<double>(), 1e-3);  // the recurrence is trained
  }
}

TEST(Gru, Float32UnderBf16Autocast) {
  torch::manual_seed(12);
  torch::nn::GRU gru(torch::nn::GRUOptions(4, 8).num_layers(1).batch_first(true));
  const torch::Tensor x = torch::randn({1, 6, 4});
  Grads plain = run(gru, x, {}, [&](const torch::Tensor& a, const torch::Tensor& b) {
    return sage::model::gru_forward(*gru, a, b);
  });
  at::autocast::set_cpu_enabled(true);
  at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
  Grads mixed = run(gru, x, {}, [&](const torch::Tensor& a, const torch::Tensor& b) {
    return sage::model::gru_forward(*gru, a, b);
  });
  at::autocast::set_cpu_enabled(false);
  at::autocast::clear_cache();
  EXPECT_EQ(mixed.out.scalar_type(), torch::kFloat);
  expect_same(mixed, plain, 0.0);
}

TEST(Gru, RejectsWhatItDoesNotCompute) {
  torch::nn::GRU dropout(torch::nn::GRUOptions(4, 8).num_layers(2).dropout(0.5).batch_first(true));
  EXPECT_THROW(sage::model::gru_forward(*dropout, torch::randn({1, 3, 4}), {}), sage::Error);
  torch::nn::GRU plain(torch::nn::GRUOptions(4, 8).batch_first(true));
  EXPECT_THROW(sage::model::gru_forward(*plain, torch::randn({1, 3, 4}, torch::kDouble), {}), sage::Error);
  EXPECT_FALSE(sage::model::gru_forward_supports(torch::randn({1, 3, 4}, torch::kDouble)));
}

}  // namespace
