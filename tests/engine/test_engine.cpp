// The engine (engine/model.h) against the LibTorch modules, on every backend this CPU runs
// (generic always), module by module and end to end, on the tiny configuration with random
// weights: float32 backends to 1e-4, bf16 to the tolerance of its 8-bit mantissa.
#include <gtest/gtest.h>

#include "engine/backend.h"
#include "engine/model.h"
#include "io/model_file.h"
#include "model/engine_bridge.h"
#include "model/model_loading.h"
#include "model/sage_model.h"
#include "model/state_dict.h"
#include "model_test_util.h"
#include "sage/error.h"
#include "test_util.h"

namespace se = sage::engine;
namespace sm = sage::model;
using sage::test::max_abs_diff;

namespace {

constexpr double kFloat32Tolerance = 1e-4;
// bf16 products (8-bit mantissa; avx512-q7 on 7-bit weights): relative to the largest magnitude
// of the reference.
constexpr double kBf16RelativeTolerance = 3e-2;

// Whether `got` is within the backend's tolerance of the LibTorch `want`.
::testing::AssertionResult close(const torch::Tensor& got, const torch::Tensor& want, se::Backend b) {
  const double diff = max_abs_diff(got, want);
  const double scale = want.abs().max().item<double>();
  const bool bf16 = b == se::Backend::Avx512Bf16 || b == se::Backend::Avx512Q7;
  const double limit = bf16 ? kBf16RelativeTolerance * scale : kFloat32Tolerance;
  if (diff <= limit && scale > 0) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << se::backend_name(b) << ": max |diff| " << diff << " (limit "
                                       << limit << ", reference scale " << scale << ")";
}

class Engine : public ::testing::Test {
 protected:
  void SetUp() override {
    model_ = sm::SageModel(sage::test::tiny_model_config());
    sage::test::randomize_weights(*model_, 21);
    model_->eval();
    const auto& c = model_->config();
    torch::manual_seed(3);
    sparse_ = torch::randn({3, c.window, 3, 18});
    upper_start_ = torch::randn({3, c.latent_length(), c.vqvae.latent_dim}) * 0.5;
    lower_start_ = torch::randn({3, c.latent_length(), c.vqvae.latent_dim}) * 0.5;
  }

  sm::SageModel model_{nullptr};
  torch::Tensor sparse_, upper_start_, lower_start_;
};

TEST_F(Engine, GenericIsAlwaysAvailableAndFirst) {
  const std::vector<se::Backend> backends = se::available_backends();
  ASSERT_FALSE(backends.empty());
  EXPECT_EQ(backends.front(), se::Backend::Generic);
  // "auto": the last available that keeps the model's weights (avx512-q7 quantises them).
  se::Backend last_exact = se::Backend::Generic;
  for (se::Backend b : backends)
    if (se::backend_table(b).exact) last_exact = b;
  EXPECT_EQ(se::best_backend(), last_exact);
  EXPECT_EQ(se::resolve_backend("auto", "x"), se::best_backend());
  EXPECT_EQ(se::resolve_backend("generic", "x"), se::Backend::Generic);
  for (se::Backend b : backends) EXPECT_EQ(se::resolve_backend(se::backend_name(b), "x"), b);
}

TEST_F(Engine, UnknownOrUnavailableBackendsFailClearly) {
  try {
    se::resolve_backend("cuda", "--backend");
    FAIL() << "accepted an unknown backend";
  } catch (const sage::Error& e) {
    EXPECT_STREQ(
        e.what(),
        "--backend: unknown backend 'cuda' (expected auto, generic, avx2, avx512, avx512-bf16, neon or "
        "avx512-q7)");
  }
  for (se::Backend b :
       {se::Backend::Avx2, se::Backend::Avx512, se::Backend::Avx512Bf16, se::Backend::Avx512Q7}) {
    if (se::backend_available(b)) continue;
    EXPECT_THROW(se::resolve_backend(se::backend_name(b), "--backend"), sage::Error);
  }
}

TEST_F(Engine, DenoisersEqualTheModulesAtEveryStep) {
  c10::InferenceMode guard;
  torch::Tensor upper = torch::randn_like(upper_start_);
  for (se::Backend backend : se::available_backends()) {
    auto engine = sm::engine_model(*model_, backend);
    for (bool lower : {false, true}) {
      sm::LatentDiffusionImpl& module = lower ? *model_->diffusion_lower : *model_->diffusion_upper;
      const se::Diffusion& diffusion = lower ? engine->diffusion_lower() : engine->diffusion_upper();
      torch::Tensor condition = module.condition(sparse_);
      const auto& steps = module.scheduler().timesteps();
      ASSERT_EQ(diffusion.ddim().timesteps(), steps);
      for (size_t s = 0; s < steps.size(); ++s) {
        torch::Tensor noisy = torch::randn_like(upper_start_);
        torch::Tensor t = torch::full({noisy.size(0)}, steps[s], torch::kLong);
        torch::Tensor want = module.denoise(noisy, t, condition, lower ? upper : torch::Tensor());
        torch::Tensor got = torch::empty_like(want);
        diffusion.denoise(sparse_.contiguous().data_ptr<float>(), sparse_.size(0),
                          lower ? upper.data_ptr<float>() : nullptr, noisy.data_ptr<float>(), s,
                          got.data_ptr<float>(), 2);
        EXPECT_TRUE(close(got, want, backend)) << (lower ? "lower" : "upper") << " step " << s;
      }
    }
  }
}

TEST_F(Engine, DecoderEqualsTheModuleOnAllFramesAndTheLast) {
  c10::InferenceMode guard;
  torch::Tensor upper = torch::randn_like(upper_start_), lower = torch::randn_like(lower_start_);
  torch::Tensor want = model_->decoder(upper, lower, sparse_);
  const int64_t B = sparse_.size(0), N = sparse_.size(1), M = want.size(-1);
  for (se::Backend backend : se::available_backends()) {
    auto engine = sm::engine_model(*model_, backend);
    torch::Tensor all = torch::empty({B, N, M}), last = torch::empty({B, M});
    for (bool last_only : {false, true})
      engine->decoder().forward(upper.data_ptr<float>(), lower.data_ptr<float>(), sparse_.data_ptr<float>(),
                                B, last_only, (last_only ? last : all).data_ptr<float>(), 2);
    EXPECT_TRUE(close(all, want, backend));
    EXPECT_TRUE(close(last, want.select(1, -1), backend));
    EXPECT_TRUE(torch::equal(last, all.select(1, -1))) << se::backend_name(backend);
  }
}

TEST_F(Engine, RefinerEqualsTheModuleAndCarriesItsState) {
  c10::InferenceMode guard;
  const auto& c = model_->config();
  torch::Tensor x = torch::randn({2, 7, c.motion_dim()});
  torch::Tensor h0 = torch::randn({c.refiner.layers, 2, c.refiner.hidden}) * 0.3;
  sm::RefinerOutput want = model_->refiner(x, h0);
  for (se::Backend backend : se::available_backends()) {
    auto engine = sm::engine_model(*model_, backend);
    sm::RefinerOutput whole = sm::engine_refine(engine->refiner(), x, h0, 2);
    EXPECT_TRUE(close(whole.refined, want.refined, backend));
    EXPECT_TRUE(close(whole.hidden, want.hidden, backend));
    // Frame by frame with the state carried gives the same frames (streaming).
    torch::Tensor h = h0;
    for (int64_t t = 0; t < x.size(1); ++t) {
      sm::RefinerOutput step = sm::engine_refine(engine->refiner(), x.narrow(1, t, 1), h, 2);
      EXPECT_LT(max_abs_diff(step.refined, whole.refined.narrow(1, t, 1)), 1e-6);
      h = step.hidden;
    }
    EXPECT_LT(max_abs_diff(h, whole.hidden), 1e-6);
  }
}

TEST_F(Engine, WholePredictionEqualsTheModules) {
  c10::InferenceMode guard;
  sm::WindowPrediction want = model_->predict_windows(sparse_, upper_start_, lower_start_);
  for (se::Backend backend : se::available_backends()) {
    auto engine = sm::engine_model(*model_, backend);
    sm::WindowPrediction got = sm::engine_predict(*engine, sparse_, upper_start_, lower_start_, nullptr, 2);
    EXPECT_TRUE(close(got.upper_latent, want.upper_latent, backend));
    EXPECT_TRUE(close(got.lower_latent, want.lower_latent, backend));
    EXPECT_TRUE(close(got.motion, want.motion, backend));
    // One thread gives the same numbers as two (the split is over output columns).
    sm::WindowPrediction one = sm::engine_predict(*engine, sparse_, upper_start_, lower_start_, nullptr, 1);
    EXPECT_LT(max_abs_diff(one.motion, got.motion), 1e-5) << se::backend_name(backend);
  }
}

TEST_F(Engine, InferenceRunsOnTheChosenBackend) {
  c10::InferenceMode guard;
  sm::InferenceOptions reference;
  reference.backend = "libtorch";
  reference.init_noise_sigma = 0;
  torch::Tensor sequence = torch::randn({30, 54});
  torch::Tensor want = model_->infer_sequence(sequence, reference);
  for (se::Backend backend : se::available_backends()) {
    sm::InferenceOptions options = reference;
    options.backend = se::backend_name(backend);
    EXPECT_TRUE(model_->runs_on_engine(options));
    EXPECT_TRUE(close(model_->infer_sequence(sequence, options), want, backend));
    EXPECT_EQ(model_->engine_model(backend).backend(), backend);
  }
  EXPECT_FALSE(model_->runs_on_engine(reference));
  sm::InferenceOptions unknown;
  unknown.backend = "fast";
  EXPECT_THROW(model_->runs_on_engine(unknown), sage::Error);
}

TEST_F(Engine, ChangedWeightsRebuildTheEnginesCopy) {
  c10::InferenceMode guard;
  const se::Model* first = &model_->engine_model(se::Backend::Generic);
  EXPECT_EQ(&model_->engine_model(se::Backend::Generic), first);  // unchanged: the same copy
  torch::Tensor before = sm::engine_predict(*first, sparse_, upper_start_, lower_start_, nullptr, 1).motion;
  {
    torch::NoGradGuard no_grad;
    model_->decoder->named_parameters()["post_quant_emb.bias"].add_(0.5);
  }
  const se::Model& second = model_->engine_model(se::Backend::Generic);
  torch::Tensor after = sm::engine_predict(second, sparse_, upper_start_, lower_start_, nullptr, 1).motion;
  EXPECT_GT(max_abs_diff(before, after), 1e-3);
  sm::WindowPrediction want = model_->predict_windows(sparse_, upper_start_, lower_start_);
  EXPECT_LT(max_abs_diff(after, want.motion), kFloat32Tolerance);
}

TEST_F(Engine, LoadsTheModelFileItselfWithTheSameNumbers) {
  sage::test::TempDir dir;
  const std::string path = dir.file("tiny.sage");
  sage::io::save_model_file(path, sm::model_file_of(*model_));
  se::Model loaded = se::Model::load(path, "generic");
  EXPECT_EQ(loaded.backend(), se::Backend::Generic);
  EXPECT_EQ(loaded.config().decoder.width, model_->config().decoder.width);
  c10::InferenceMode guard;
  auto exported = sm::engine_model(*model_, se::Backend::Generic);
  torch::Tensor a = sm::engine_predict(loaded, sparse_, upper_start_, lower_start_, nullptr, 1).motion;
  torch::Tensor b = sm::engine_predict(*exported, sparse_, upper_start_, lower_start_, nullptr, 1).motion;
  EXPECT_TRUE(torch::equal(a, b));

  // Half precision: float16 weights converted exactly, so the same as the module after the same
  // rounding of its weights.
  const std::string half = dir.file("half.sage");
  sage::io::save_model_file(half, sm::model_file_of(*model_), /*half_precision=*/true);
  sm::SageModel rounded = sm::load_sage_model(half, torch::kCPU);
  se::Model loaded_half = se::Model::load(half, "generic");
  torch::Tensor c = sm::engine_predict(loaded_half, sparse_, upper_start_, lower_start_, nullptr, 1).motion;
  torch::Tensor d = rounded->predict_windows(sparse_, upper_start_, lower_start_).motion;
  EXPECT_LT(max_abs_diff(c, d), kFloat32Tolerance);
}

TEST_F(Engine, AWeightOfTheWrongShapeOrMissingIsAFileError) {
  se::Weights weights = sm::engine_weights(*model_);
  se::Weights missing("m.sage");
  try {
    se::Model(model_->config(), missing, se::Backend::Generic);
    FAIL() << "built a model without weights";
  } catch (const sage::Error& e) {
    EXPECT_EQ(e.kind(), sage::ErrorKind::File);
    EXPECT_NE(std::string(e.what()).find("m.sage[diffusion_upper.cond_encoder.weight]: missing weight"),
              std::string::npos)
        << e.what();
  }
  sage::engine::ModelConfig wider = model_->config();
  wider.decoder.width *= 2;
  try {
    se::Model(wider, weights, se::Backend::Generic);
    FAIL() << "built a model on weights of another width";
  } catch (const sage::Error& e) {
    EXPECT_EQ(e.kind(), sage::ErrorKind::File);
    EXPECT_NE(std::string(e.what()).find("expected shape ("), std::string::npos) << e.what();
  }
}

TEST_F(Engine, ExpectedWeightsAreTheModulesInferenceTensors) {
  // What the engine reads, by name and shape, is exactly the modules' float tensors of the four
  // inference networks (the VQ-VAEs only train).
  std::map<std::string, std::vector<int64_t>> modules;
  for (const auto& [name, tensor] : sm::named_state(*model_)) {
    if (!tensor.is_floating_point() || name.rfind("vqvae", 0) == 0) continue;
    modules.emplace(name, tensor.sizes().vec());
  }
  const auto expected = se::expected_weights(model_->config());
  EXPECT_EQ(expected, modules);
  // Stand-in zeros build a model that runs (and so can seed the model-file fuzzer).
  se::Weights zeros = se::Weights::stand_in();
  se::Model model(model_->config(), zeros, se::Backend::Generic);
  EXPECT_EQ(zeros.arrays().size(), expected.size());
}

TEST(EngineDdim, EqualsTheTensorScheduler) {
  for (const char* schedule : {"squaredcos_cap_v2", "linear", "scaled_linear"}) {
    sage::engine::DiffusionConfig c;
    c.beta_schedule = schedule;
    c.eta = 0.5;
    se::Ddim ddim(c);
    sm::DdimScheduler scheduler(c);
    torch::Tensor ab = scheduler.alphas_cumprod();
    ASSERT_EQ(int64_t(ddim.alphas_cumprod().size()), ab.numel());
    EXPECT_TRUE(torch::equal(torch::tensor(ddim.alphas_cumprod()), ab)) << schedule;
    EXPECT_EQ(scheduler.timesteps(), ddim.timesteps());
    torch::Tensor z0 = torch::randn({40}), x = torch::randn({40}), noise = torch::randn({40});
    for (int64_t t : ddim.timesteps()) {
      torch::Tensor want = scheduler.step(z0, t, x, noise), got = x.clone();
      ddim.step(z0.data_ptr<float>(), t, got.data_ptr<float>(), noise.data_ptr<float>(), 40);
      EXPECT_LT(max_abs_diff(got, want), 1e-6) << schedule << " t " << t;
    }
  }
}

TEST(EngineNoise, IsStandardNormalAndDeterministic) {
  se::NormalSource a(7), b(7), c(8);
  std::vector<float> x(20000), y(20000), z(20000);
  a.fill(x.data(), 20000, 1.0f);
  b.fill(y.data(), 20000, 1.0f);
  c.fill(z.data(), 20000, 2.0f);
  EXPECT_EQ(x, y);
  EXPECT_NE(x, z);
  double mean = 0, var = 0, var_z = 0;
  for (float v : x) mean += v / 20000.0;
  for (float v : x) var += (v - mean) * (v - mean) / 20000.0;
  for (float v : z) var_z += v * v / 20000.0;
  EXPECT_NEAR(mean, 0.0, 0.03);
  EXPECT_NEAR(var, 1.0, 0.05);
  EXPECT_NEAR(var_z, 4.0, 0.2);
}

}  // namespace
