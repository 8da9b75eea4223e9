// The pieces that make a data-parallel step one process's step: every random draw over a batch
// takes the whole batch's randomness and keeps the shard's rows, and the VQ-VAE's batch
// statistics see every rank's rows (model/batch_shard.h), on 2 ranks of a Gloo group in one
// process (a thread a rank).
#include <gtest/gtest.h>

#include "dist/group.h"
#include "dist/world.h"
#include "two_ranks.h"
#include "model/batch_shard.h"
#include "model/latent_diffusion.h"
#include "model/sage_model.h"
#include "model/vqvae.h"
#include "train/dataset.h"

namespace {

using sage::dist::Group;
using sage::test::on_two_ranks;
namespace model = sage::model;

// The draws of a training step over `rows` (batch first), then one draw after them.
std::vector<torch::Tensor> draws(const torch::Tensor& rows) {
  const int64_t B = rows.size(0);
  std::vector<torch::Tensor> out;
  out.push_back(model::batch_dropout(rows.contiguous(), 0.3, true));
  out.push_back(model::batch_dropout(rows, 0.3, true));  // not contiguous: torch::dropout's layout
  out.push_back(model::draw_normal({B, 3, 4}, c10::nullopt, torch::TensorOptions()));
  out.push_back(model::draw_normal({B, 5}, model::make_generator(11), torch::TensorOptions()));
  out.push_back(
      sage::train::mask_part_joints(rows.reshape({B, 2, 3, 7}).narrow(3, 0, 6), 0, 0.5, 0.01, c10::nullopt));
  out.push_back(
      model::draw_batch_rows({B}, [](at::IntArrayRef whole) { return torch::randint(100, whole); }));
  out.push_back(torch::rand({3}));  // where the generator is left
  return out;
}

TEST(BatchShard, ShardsDrawTheWholeBatchsRandomnessAndKeepTheirRows) {
  const int64_t B = 5;
  torch::manual_seed(1);
  const torch::Tensor x = torch::randn({B, 7, 6}).permute({0, 2, 1});  // batch outermost in memory
  torch::manual_seed(3);
  const std::vector<torch::Tensor> whole = draws(x);
  for (const auto& [offset, local] : std::vector<std::pair<int64_t, int64_t>>{{0, 3}, {3, 2}}) {
    torch::manual_seed(3);
    model::BatchShardScope shard({offset, local, B, nullptr});
    const std::vector<torch::Tensor> part = draws(x.narrow(0, offset, local));
    for (size_t k = 0; k + 1 < part.size(); ++k)
      EXPECT_TRUE(torch::equal(part[k], whole[k].narrow(0, offset, local)))
          << "draw " << k << " at " << offset;
    EXPECT_TRUE(torch::equal(part.back(), whole.back())) << "the generator after the shard at " << offset;
  }
  // A draw whose first dimension is not the shard's rows is refused, not silently wrong.
  model::BatchShardScope shard({0, 3, B, nullptr});
  EXPECT_THROW(model::draw_normal({4, 2}, c10::nullopt, torch::TensorOptions()), c10::Error);
  EXPECT_THROW(model::gather_batch_rows(torch::zeros({3, 2})), c10::Error);  // no gather here
}

TEST(BatchShard, GatheredRowsCarryTheirGradientsBackSummedOverTheRanks) {
  std::vector<torch::Tensor> gathered(2), grads(2);
  on_two_ranks([&](Group& group) {
    const int r = group.rank();
    // Rank 0 has 2 rows, rank 1 one.
    torch::Tensor mine =
        (torch::arange(r == 0 ? 4 : 2, torch::kFloat).view({-1, 2}) + 10 * r).requires_grad_();
    torch::Tensor all = group.gather_rows(mine, r == 0 ? 0 : 2, 3, "test");
    // Each rank weights the rows its own way; the gradient of a row is the sum of the weights.
    (all * torch::full({3, 2}, r + 1.0)).sum().backward();
    gathered[size_t(r)] = all.detach();
    grads[size_t(r)] = mine.grad();
  });
  const torch::Tensor expected = torch::tensor({0.f, 1.f, 2.f, 3.f, 10.f, 11.f}).view({3, 2});
  for (const auto& all : gathered) EXPECT_TRUE(torch::equal(all, expected));
  EXPECT_TRUE(torch::equal(grads[0], torch::full({2, 2}, 3.0)));
  EXPECT_TRUE(torch::equal(grads[1], torch::full({1, 2}, 3.0)));
}

// One training forward and backward of a quantizer: its codebooks after the forward pass's
// update, their gradients, the usage and the input's gradient.
struct QuantizerStep {
  std::vector<torch::Tensor> codebooks, codebook_grads;
  torch::Tensor usage, input_grad;
};

QuantizerStep quantizer_step(model::VectorQuantizer& q, const torch::Tensor& z, double share) {
  q->train();
  torch::Tensor input = z.clone().requires_grad_();
  model::QuantizerOutput out = q->forward(input);
  ((out.commitment.mean() + out.contrastive) * share).backward();
  QuantizerStep step;
  for (int64_t i = 0; i < 2; ++i) {
    step.codebooks.push_back(q->codebook(i)->weight.detach().clone());
    step.codebook_grads.push_back(q->codebook(i)->weight.grad().clone());
  }
  step.usage = q->usage().clone();
  step.input_grad = input.grad();
  return step;
}

TEST(BatchShard, TheQuantizerTrainsOnTwoRanksAsOnOne) {
  sage::engine::VqvaeConfig config;
  config.latent_dim = 8;
  config.codebooks = 2;
  config.codebook_size = 4;
  auto make = [&] {
    torch::manual_seed(5);
    return model::VectorQuantizer(config);
  };
  model::VectorQuantizer alone = make();
  std::vector<model::VectorQuantizer> ranks{make(), make()};
  torch::manual_seed(6);
  const torch::Tensor z = torch::randn({6, 4, 8}) * 0.3;  // 6 windows of 4 latents
  const QuantizerStep one = quantizer_step(alone, z, 1.0);
  std::vector<QuantizerStep> two(2);
  on_two_ranks([&](Group& group) {
    const int r = group.rank();
    const int64_t offset = r * 3, local = 3;
    model::BatchShardScope shard({offset, local, 6, [&](const torch::Tensor& x) {
                                    const int64_t k = x.size(0) / local;
                                    return group.gather_rows(x, offset * k, 6 * k, "test");
                                  }});
    QuantizerStep step = quantizer_step(ranks[size_t(r)], z.narrow(0, offset, local), 0.5);
    group.all_reduce_sum(step.codebook_grads, "test");
    two[size_t(r)] = step;
  });
  auto close = [](const torch::Tensor& a, const torch::Tensor& b) {
    return torch::allclose(a, b, 1e-5, 1e-7);
  };
  for (int r = 0; r < 2; ++r) {
    const QuantizerStep& step = two[size_t(r)];
    EXPECT_TRUE(close(step.usage, one.usage)) << "rank " << r;
    for (size_t i = 0; i < 2; ++i) {
      EXPECT_TRUE(close(step.codebooks[i], one.codebooks[i])) << "rank " << r << " codebook " << i;
      EXPECT_TRUE(close(step.codebook_grads[i], one.codebook_grads[i])) << "rank " << r << " codebook " << i;
    }
    EXPECT_TRUE(close(step.input_grad, one.input_grad.narrow(0, 3 * r, 3))) << "rank " << r;
  }
  EXPECT_GT(one.usage.sum().item<float>(), 0.0f);
}

}  // namespace
