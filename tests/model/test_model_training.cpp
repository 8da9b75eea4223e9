// Training-time behaviours (SAGE.md sections 3-4) on tiny hand-made cases, the DDIM scheduler's
// arithmetic, the sparse layouts and the sliding windows.
#include <gtest/gtest.h>

#include <ATen/autocast_mode.h>

#include <cmath>

#include "model/ddim_scheduler.h"
#include "model/latent_diffusion.h"
#include "model/sage_model.h"
#include "data/features.h"
#include "model/vqvae.h"
#include "model_test_util.h"
#include "sage/error.h"

namespace sm = sage::model;
using sage::test::max_abs_diff;

namespace {

// Two codebooks of two 2-d entries (4 entries in all).
sage::engine::VqvaeConfig hand_quantizer_config() {
  sage::engine::VqvaeConfig c;
  c.latent_dim = 4;
  c.codebooks = 2;
  c.codebook_size = 2;
  return c;
}

double cross_entropy_toward_first(const std::vector<std::vector<double>>& logits) {
  double total = 0;
  for (const auto& row : logits) {
    double sum = 0;
    for (double l : row) sum += std::exp(l - row[0]);
    total += std::log(sum);
  }
  return total / double(logits.size());
}

}  // namespace

TEST(QuantizerTraining, UsageEmaReinitAndContrastiveOnHandMadeCase) {
  sm::VectorQuantizer q(hand_quantizer_config());
  {
    torch::NoGradGuard no_grad;
    q->codebook(0)->weight.copy_(torch::tensor({{0.f, 0.f}, {10.f, 10.f}}));
    q->codebook(1)->weight.copy_(torch::tensor({{5.f, 5.f}, {-1.f, -1.f}}));
  }
  // Features: codebook 0 sees (1,0), (0,2) -> both entry 0; codebook 1 sees (-1,0), (-2,-1) ->
  // both entry 1.
  torch::Tensor z = torch::tensor({{{1.f, 0.f, -1.f, 0.f}, {0.f, 2.f, -2.f, -1.f}}}).requires_grad_();
  q->train();
  sm::QuantizerOutput out = q->forward(z);

  EXPECT_TRUE(torch::equal(out.indices, torch::tensor({{{0, 1}, {0, 1}}}, torch::kLong)));
  // (|f - e|^2 summed over both chunks) / 4 dims, times (1 + beta).
  EXPECT_LT(max_abs_diff(out.commitment, torch::tensor({{1.0f, 2.5f}})), 1e-6);
  EXPECT_LT(max_abs_diff(out.zq, torch::tensor({{{0.f, 0.f, -1.f, -1.f}, {0.f, 0.f, -1.f, -1.f}}})), 1e-6);

  // Usage EMA from zero: 0.01 * batch usage.
  EXPECT_LT(max_abs_diff(q->usage(), torch::tensor({{0.01f, 0.f}, {0.f, 0.01f}})), 1e-8);

  // Re-initialisation: d = exp(-(usage * 4 * 10) / 0.01 - 1e-3); used entries (usage 0.01,
  // d = e^-40) stay, unused ones (d = e^-0.001) move onto their closest feature.
  const double dead = std::exp(-1e-3);
  torch::Tensor expected0 = torch::tensor({{0.0, 0.0}, {10 * (1 - dead), 10 * (1 - dead) + 2 * dead}});
  torch::Tensor expected1 = torch::tensor({{5 * (1 - dead) - dead, 5 * (1 - dead)}, {-1.0, -1.0}});
  EXPECT_LT(max_abs_diff(q->codebook(0)->weight, expected0), 1e-5);
  EXPECT_LT(max_abs_diff(q->codebook(1)->weight, expected1), 1e-5);

  // Contrastive term on codebooks 0 and 1: per entry [nearest, farthest half (1 of 2)] / 0.07.
  const double T = 0.07;
  double ce0 = cross_entropy_toward_first({{-1 / T, -4 / T}, {-164 / T, -181 / T}});
  double ce1 = cross_entropy_toward_first({{-61 / T, -85 / T}, {-1 / T, -1 / T}});
  EXPECT_NEAR(out.contrastive.item<double>(), ce0 + ce1, 1e-5);
  EXPECT_NEAR(ce1, std::log(2.0) / 2, 1e-6);

  // Straight-through: d zq / d z = 1.
  out.zq.sum().backward();
  EXPECT_TRUE(torch::allclose(z.grad(), torch::ones_like(z)));

  // Eval mode changes nothing and has no contrastive term.
  torch::Tensor prob = q->usage().clone(), w0 = q->codebook(0)->weight.clone();
  q->eval();
  sm::QuantizerOutput again = q->forward(z.detach());
  EXPECT_TRUE(torch::equal(q->usage(), prob));
  EXPECT_TRUE(torch::equal(q->codebook(0)->weight, w0));
  EXPECT_EQ(again.contrastive.item<float>(), 0.0f);
}

TEST(QuantizerTraining, RunsInFloat32UnderBf16Autocast) {
  // Training in bf16 runs the encoder under CPU autocast; the nearest-entry search must not.
  sage::engine::VqvaeConfig config = sage::test::tiny_model_config().vqvae;
  sm::VectorQuantizer q(config);
  q->eval();
  torch::manual_seed(5);
  // Features a hair apart in distance to their two nearest entries: bf16 distances tie or swap.
  torch::Tensor z = torch::randn({4, 6, config.latent_dim}) * 0.05;
  sm::QuantizerOutput mixed;
  {
    at::autocast::set_cpu_enabled(true);
    at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
    mixed = q->forward(z.to(torch::kBFloat16).to(torch::kFloat));
    at::autocast::set_cpu_enabled(false);
    at::autocast::clear_cache();
  }
  EXPECT_EQ(mixed.zq.scalar_type(), torch::kFloat);
  EXPECT_EQ(mixed.commitment.scalar_type(), torch::kFloat);
  sm::QuantizerOutput rounded = q->forward(z.to(torch::kBFloat16).to(torch::kFloat));
  EXPECT_TRUE(torch::equal(mixed.indices, rounded.indices));
  EXPECT_TRUE(torch::equal(mixed.zq, rounded.zq));
}

TEST(QuantizerTraining, ContrastiveLogitsAverageTheNearestFewAndKeepTheFarthestHalf) {
  sage::engine::VqvaeConfig config = hand_quantizer_config();  // 4 entries in all
  sm::VectorQuantizer q(config);
  // M = 8 features, 1 entry: nearest max(1, 8 / 4) = 2 averaged, farthest 4 kept.
  torch::Tensor sim = torch::tensor({-3.f, -1.f, -8.f, -2.f, -5.f, -7.f, -4.f, -6.f}).unsqueeze(1);
  torch::Tensor logits = q->contrastive_logits(sim);
  torch::Tensor expected = torch::tensor({{-1.5f, -8.f, -7.f, -6.f, -5.f}}) / 0.07;
  EXPECT_LT(max_abs_diff(logits, expected), 1e-4);
}

TEST(QuantizerTraining, SimilarityIsMinusSquaredDistance) {
  sm::VectorQuantizer q(hand_quantizer_config());
  torch::Tensor f = torch::randn({5, 2});
  torch::Tensor w = q->codebook(1)->weight.detach();
  torch::Tensor direct = -(f.unsqueeze(1) - w.unsqueeze(0)).pow(2).sum(-1);
  EXPECT_LT(max_abs_diff(q->similarity(f, 1), direct), 1e-5);
}

TEST(DiffusionTraining, ConditionMaskingSetsTwoRowsPerSampleInTrainingOnly) {
  sage::engine::ModelConfig config = sage::test::tiny_model_config();
  config.diffusion.width = 396;  // so that cond_encoder2 can be the identity
  config.diffusion.heads = 4;
  sm::LatentDiffusion diffusion(config, /*lower=*/false);
  {
    torch::NoGradGuard no_grad;
    auto parameters = diffusion->named_parameters();
    parameters["cond_encoder2.weight"].copy_(torch::eye(396));
    parameters["cond_encoder2.bias"].zero_();
  }
  torch::manual_seed(3);
  torch::Tensor sparse = torch::randn({16, 20, 3, 18});
  torch::NoGradGuard no_grad;
  diffusion->eval();
  torch::Tensor clean = diffusion->condition(sparse).view({16, 20, 22, 18});
  diffusion->train();
  torch::Tensor masked = diffusion->condition(sparse).view({16, 20, 22, 18});
  for (int64_t b = 0; b < 16; ++b) {
    int64_t rows_masked = 0;
    for (int64_t r = 0; r < 22; ++r) {
      torch::Tensor row = masked[b].select(1, r);
      if (torch::allclose(row, torch::full_like(row, 0.01f))) {
        ++rows_masked;
      } else {
        EXPECT_TRUE(torch::equal(row, clean[b].select(1, r)));
      }
    }
    // Two draws with replacement: one or two distinct rows.
    EXPECT_GE(rows_masked, 1);
    EXPECT_LE(rows_masked, 2);
  }
}

TEST(DiffusionTraining, ForwardIsReproducibleWithAGenerator) {
  sage::engine::ModelConfig config = sage::test::tiny_model_config();
  config.diffusion.condition_mask_rows = 0;
  sm::LatentDiffusion diffusion(config, /*lower=*/true);
  torch::Tensor clean = torch::randn({4, 10, 48}), upper = torch::randn({4, 10, 48});
  torch::Tensor sparse = torch::randn({4, 20, 3, 18});
  torch::Tensor a = diffusion->forward(clean, sparse, upper, sm::make_generator(9));
  torch::Tensor b = diffusion->forward(clean, sparse, upper, sm::make_generator(9));
  torch::Tensor c = diffusion->forward(clean, sparse, upper, sm::make_generator(10));
  EXPECT_EQ(a.sizes(), clean.sizes());
  EXPECT_TRUE(torch::equal(a, b));
  EXPECT_FALSE(torch::equal(a, c));
}

TEST(StackTraining, DropoutOnlyInTraining) {
  sm::StackOptions options;
  options.width = 16;
  options.layers = 1;
  options.max_length = 32;
  options.input_dropout = 0.1;
  sm::TransformerStack stack(options);
  torch::Tensor x = torch::randn({2, 20, 16});
  torch::NoGradGuard no_grad;
  stack->eval();
  EXPECT_TRUE(torch::equal(stack(x), stack(x)));
  EXPECT_EQ(stack(x).sizes(), (std::vector<int64_t>{2, 10, 16}));
  stack->train();
  EXPECT_FALSE(torch::equal(stack(x), stack(x)));
}

TEST(DdimScheduler, ReleasedScheduleAndStepArithmetic) {
  sage::engine::DiffusionConfig config;
  sm::DdimScheduler scheduler(config);
  EXPECT_EQ(scheduler.timesteps(), (std::vector<int64_t>{800, 600, 400, 200, 0}));
  // Cosine schedule, in double precision.
  auto abar = [](double u) { return std::pow(std::cos((u + 0.008) / 1.008 * M_PI / 2), 2); };
  double product = 1;
  std::vector<double> expected;
  for (int i = 0; i < 1000; ++i) {
    product *= 1 - std::min(1 - abar((i + 1) / 1000.0) / abar(i / 1000.0), 0.999);
    expected.push_back(product);
  }
  torch::Tensor ab = scheduler.alphas_cumprod();
  EXPECT_LT(max_abs_diff(ab, torch::tensor(expected)), 1e-5);

  torch::Tensor x = torch::randn({2, 3}), z0 = torch::randn({2, 3});
  for (int64_t t : scheduler.timesteps()) {
    double a = ab[t].item<double>(), ap = ab[std::max<int64_t>(t - 200, 0)].item<double>();
    torch::Tensor eps = (x - std::sqrt(a) * z0) / std::sqrt(1 - a);
    torch::Tensor manual = std::sqrt(ap) * z0 + std::sqrt(1 - ap) * eps;
    EXPECT_LT(max_abs_diff(scheduler.step(z0, t, x), manual), 1e-5) << t;
  }
  torch::Tensor noise = torch::randn({2, 3});
  torch::Tensor t = torch::tensor({0, 999}, torch::kLong);
  torch::Tensor noisy = scheduler.add_noise(z0, noise, t);
  for (int64_t i = 0; i < 2; ++i) {
    double a = ab[t[i].item<int64_t>()].item<double>();
    EXPECT_LT(max_abs_diff(noisy[i], std::sqrt(a) * z0[i] + std::sqrt(1 - a) * noise[i]), 1e-6);
  }
}

TEST(SparseLayout, FeatureMajorAndJointMajorRoundTrip) {
  // Frame: [rot h, rot l, rot r | drot x3 | p x3 | dp x3] with value = feature index.
  torch::Tensor f = torch::arange(54, torch::kFloat);
  torch::Tensor j = sage::data::sparse_to_joint_major(f);
  ASSERT_EQ(j.sizes(), (std::vector<int64_t>{3, 18}));
  // Left wrist (joint 1): rot 6..11, drot 24..29, p 39..41, dp 48..50.
  std::vector<float> wrist{6, 7, 8, 9, 10, 11, 24, 25, 26, 27, 28, 29, 39, 40, 41, 48, 49, 50};
  EXPECT_TRUE(torch::equal(j[1], torch::tensor(wrist)));
  torch::Tensor batch = torch::randn({4, 20, 54});
  EXPECT_TRUE(
      torch::equal(sage::data::sparse_to_feature_major(sage::data::sparse_to_joint_major(batch)), batch));
}

TEST(SlidingWindows, LeftPadWithTheFirstFrame) {
  torch::Tensor seq = torch::arange(5, torch::kFloat).view({5, 1, 1}).expand({5, 3, 18}).contiguous();
  torch::Tensor w = sm::sliding_windows(seq, 4);
  ASSERT_EQ(w.sizes(), (std::vector<int64_t>{5, 4, 3, 18}));
  auto frames = [&](int64_t t) {
    std::vector<float> out;
    for (int64_t i = 0; i < 4; ++i) out.push_back(w[t][i][0][0].item<float>());
    return out;
  };
  EXPECT_EQ(frames(0), (std::vector<float>{0, 0, 0, 0}));
  EXPECT_EQ(frames(2), (std::vector<float>{0, 0, 1, 2}));
  EXPECT_EQ(frames(4), (std::vector<float>{1, 2, 3, 4}));
}

TEST(SageModel, SeededNoiseIsReproducibleAndSigmaZeroDeterministic) {
  sm::SageModel model(sage::test::tiny_model_config());
  model->eval();
  torch::Tensor sparse = torch::randn({6, 54});
  auto run = [&](std::optional<double> sigma, uint64_t seed) {
    sm::InferenceOptions options;
    options.init_noise_sigma = sigma;
    options.generator = sm::make_generator(seed);
    return model->infer_sequence(sparse, options);
  };
  torch::Tensor a = run(std::nullopt, 1), b = run(std::nullopt, 1), c = run(std::nullopt, 2);
  EXPECT_EQ(a.sizes(), (std::vector<int64_t>{6, 132}));
  EXPECT_TRUE(torch::equal(a, b));
  EXPECT_FALSE(torch::equal(a, c));
  EXPECT_TRUE(torch::equal(run(0.0, 1), run(0.0, 2)));
  model->train();
  EXPECT_THROW(model->infer_sequence(sparse), sage::Error);
}
