// The fast inference path (model/fast_pipeline.h) against the modules' own forward, module by
// module and end to end, on the tiny configuration with random weights.
#include <gtest/gtest.h>

#include "model/fast_pipeline.h"
#include "model/sage_model.h"
#include "model_test_util.h"

namespace sm = sage::model;
using sage::test::max_abs_diff;

namespace {

// float32 fast path: the same products in another order.
constexpr double kFp32Tolerance = 1e-5;
// bf16 products (8-bit mantissa): relative to the largest magnitude of the plain result.
constexpr double kBf16RelativeTolerance = 3e-2;

double relative_diff(const torch::Tensor& fast, const torch::Tensor& plain) {
  return max_abs_diff(fast, plain) / plain.abs().max().item<double>();
}

class FastPath : public ::testing::Test {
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

TEST_F(FastPath, DenoisersEqualThePlainOnesAtEveryStep) {
  c10::InferenceMode guard;
  for (bool bf16 : {false, true}) {
    if (bf16 && !sm::bf16_matmul_supported(torch::kCPU)) continue;
    sm::FastPipeline& fast = model_->fast_pipeline(bf16);
    ASSERT_EQ(fast.bf16(), bf16);
    torch::Tensor upper = torch::randn_like(upper_start_);
    for (bool lower : {false, true}) {
      sm::LatentDiffusionImpl& diffusion =
          lower ? *model_->diffusion_lower : *model_->diffusion_upper;
      const sm::FastPipeline::Denoiser& denoiser = lower ? fast.lower() : fast.upper();
      // Where the CPU has the kernels they run the denoiser and its blocks, in bf16 or float32.
      if (sm::cpu_kernels::float32_available()) {
        ASSERT_TRUE(denoiser.packed);
        EXPECT_TRUE(denoiser.blocks.empty());
        EXPECT_EQ(denoiser.packed->blocks.empty(), !bf16);
        EXPECT_EQ(denoiser.packed->blocks_f32.empty(), bf16);
      }
      torch::Tensor condition = diffusion.condition(sparse_);
      auto terms = denoiser.frame_terms(condition, lower ? upper : torch::Tensor());
      const auto& steps = diffusion.scheduler().timesteps();
      for (size_t s = 0; s < steps.size(); ++s) {
        torch::Tensor t = torch::full({sparse_.size(0)}, steps[s], torch::kLong);
        torch::Tensor plain = diffusion.denoiser_upper(upper_start_, t, condition,
                                                       lower ? upper : torch::Tensor());
        torch::Tensor got = denoiser.forward(upper_start_, s, terms);
        SCOPED_TRACE((lower ? "lower, step " : "upper, step ") + std::to_string(s) +
                     (bf16 ? ", bf16" : ", fp32"));
        if (bf16) {
          EXPECT_LT(relative_diff(got, plain), kBf16RelativeTolerance);
        } else {
          EXPECT_LT(max_abs_diff(got, plain), kFp32Tolerance);
        }
      }
    }
  }
}

TEST_F(FastPath, PredictWindowsEqualsThePlainPath) {
  c10::InferenceMode guard;
  sm::WindowPrediction plain = model_->predict_windows(sparse_, upper_start_, lower_start_);
  for (bool bf16 : {false, true}) {
    if (bf16 && !sm::bf16_matmul_supported(torch::kCPU)) continue;
    sm::FastPipeline& pipeline = model_->fast_pipeline(bf16);
    EXPECT_EQ(pipeline.decoder().active, sm::cpu_kernels::float32_available());
    sm::WindowPrediction fast = pipeline.predict_windows(sparse_, upper_start_, lower_start_);
    SCOPED_TRACE(bf16 ? "bf16" : "fp32");
    if (bf16) {
      EXPECT_LT(relative_diff(fast.upper_latent, plain.upper_latent), kBf16RelativeTolerance);
      EXPECT_LT(relative_diff(fast.lower_latent, plain.lower_latent), kBf16RelativeTolerance);
      EXPECT_LT(relative_diff(fast.motion, plain.motion), kBf16RelativeTolerance);
    } else {
      EXPECT_LT(max_abs_diff(fast.upper_latent, plain.upper_latent), kFp32Tolerance);
      EXPECT_LT(max_abs_diff(fast.lower_latent, plain.lower_latent), kFp32Tolerance);
      EXPECT_LT(max_abs_diff(fast.motion, plain.motion), kFp32Tolerance);
    }
  }
}

TEST_F(FastPath, EachPartSampledAloneEqualsTheWholePrediction) {
  c10::InferenceMode guard;
  for (bool bf16 : {false, true}) {
    if (bf16 && !sm::bf16_matmul_supported(torch::kCPU)) continue;
    sm::FastPipeline& pipeline = model_->fast_pipeline(bf16);
    sm::WindowPrediction whole = pipeline.predict_windows(sparse_, upper_start_, lower_start_);
    torch::Tensor upper = pipeline.sample_upper(sparse_, upper_start_);
    EXPECT_TRUE(torch::equal(upper, whole.upper_latent));
    EXPECT_TRUE(torch::equal(pipeline.sample_lower(sparse_, lower_start_, upper), whole.lower_latent));
  }
}

TEST_F(FastPath, SequencesAndStreamsEqualThePlainPath) {
  torch::manual_seed(8);
  torch::Tensor sequence = torch::randn({25, 54});
  sm::InferenceOptions options;
  options.batch_size = 7;  // several batches, the last one partial
  options.fast = false;
  options.generator = sm::make_generator(4);
  torch::Tensor plain = model_->infer_sequence(sequence, options);
  options.fast = true;
  options.bf16 = false;
  options.generator = sm::make_generator(4);  // the same initial latents
  torch::Tensor fast = model_->infer_sequence(sequence, options);
  EXPECT_LT(max_abs_diff(fast, plain), kFp32Tolerance);
  {
    c10::InferenceMode guard;
    EXPECT_EQ(model_->fast_pipeline(false).refiner().active, sm::cpu_kernels::float32_available());
  }

  options.generator = sm::make_generator(4);
  sm::SageStream fast_stream(model_, options);
  options.fast = false;
  options.generator = sm::make_generator(4);
  sm::SageStream plain_stream(model_, options);
  for (int64_t t = 0; t < 4; ++t) {
    torch::Tensor a = fast_stream.push(sequence[t]), b = plain_stream.push(sequence[t]);
    EXPECT_LT(max_abs_diff(a, b), kFp32Tolerance) << "frame " << t;
  }
}

TEST_F(FastPath, SnapshotFollowsChangedWeights) {
  c10::InferenceMode guard;
  sm::FastPipeline* first = &model_->fast_pipeline(false);
  EXPECT_EQ(&model_->fast_pipeline(false), first);  // unchanged weights: the same snapshot
  {
    c10::InferenceMode off(false);
    torch::NoGradGuard no_grad;
    model_->diffusion_upper->denoiser_upper->last->bias.add_(0.5);
  }
  sm::WindowPrediction plain = model_->predict_windows(sparse_, upper_start_, lower_start_);
  sm::WindowPrediction fast =
      model_->fast_pipeline(false).predict_windows(sparse_, upper_start_, lower_start_);
  EXPECT_LT(max_abs_diff(fast.motion, plain.motion), kFp32Tolerance);
}

TEST_F(FastPath, TrainingModeAndGradientsKeepThePlainPath) {
  // With gradients enabled the options overload must give a result that backpropagates.
  sm::InferenceOptions options;
  options.init_noise_sigma = 0;
  sm::WindowPrediction out = model_->predict_windows(sparse_, options);
  EXPECT_TRUE(out.motion.requires_grad());
}

}  // namespace
