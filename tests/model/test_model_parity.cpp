// Parity of every network and of the online pipeline with the independent PyTorch reference
// (tests/model/reference/sage_reference.py): random weights and inputs, CPU fp32, eval mode.
#include <gtest/gtest.h>

#include "engine/backend.h"

#include <cstdio>
#include <fstream>

#include "io/npy.h"
#include "model/sage_model.h"
#include "data/features.h"
#include "model/transformer_stack.h"
#include "model_test_util.h"
#include "test_util.h"

namespace sm = sage::model;
using sage::test::max_abs_diff;

namespace {

constexpr double kTolerance = 1e-4;

// Float32 inference: the modules' own forward, and the engine on its float32 backends.
std::vector<std::string> float32_backends() {
  std::vector<std::string> out{"libtorch", "generic"};
  for (auto b : {sage::engine::Backend::Avx2, sage::engine::Backend::Avx512})
    if (sage::engine::backend_available(b)) out.push_back(sage::engine::backend_name(b));
  return out;
}
sm::InferenceOptions float32_options(const std::string& backend) {
  sm::InferenceOptions options;
  options.backend = backend;
  return options;
}
const std::vector<int64_t> kTimesteps{999, 800, 500, 1, 0};

class ModelParity : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!sage::test::python_available()) return;
    dir_ = new sage::test::TempDir();
    model_ = new sm::SageModel(sage::test::tiny_model_config());
    sage::test::randomize_weights(**model_, 11);
    (*model_)->eval();
    const auto& c = (*model_)->config();
    const int64_t D = c.vqvae.latent_dim, half = c.latent_length(), N = c.window;
    torch::manual_seed(5);
    auto& in = inputs_;
    in["vq.sparse"] = torch::randn({3, N, 3, 18});
    in["vq_upper.x"] = torch::randn({3, N, 14 * 6}) * 0.5;
    in["vq_lower.x"] = torch::randn({3, N, 9 * 6}) * 0.5;
    in["den.sparse"] = torch::randn({2, N, 3, 18});
    in["den.noisy"] = torch::randn({2, half, D});
    in["den.upper"] = torch::randn({2, half, D});
    in["den.t"] = torch::tensor(kTimesteps, torch::kLong);
    in["pw.sparse"] = torch::randn({2, N, 3, 18});
    in["pw.start_upper"] = torch::randn({2, half, D}) * 0.5;
    in["pw.start_lower"] = torch::randn({2, half, D}) * 0.5;
    in["dec.sparse"] = torch::randn({2, N, 3, 18});
    in["dec.upper"] = torch::randn({2, half, D});
    in["dec.lower"] = torch::randn({2, half, D});
    in["ref.x"] = torch::randn({2, 30, 132});
    in["seq.sparse"] = torch::randn({27, 54});

    std::ofstream(dir_->file("config.json")) << sage::engine::model_config_document(c);
    sage::io::write_npz(dir_->file("weights.npz"), sage::test::state_map(**model_));
    sage::io::write_npz(dir_->file("inputs.npz"), inputs_);
    const std::string script = std::string(SAGE_SOURCE_DIR) + "/tests/model/reference/sage_reference.py";
    auto result = sage::test::run_command("/usr/bin/python3 " + script + " " + dir_->file("config.json") +
                                          " " + dir_->file("weights.npz") + " " + dir_->file("inputs.npz") +
                                          " " + dir_->file("out.npz"));
    python_log_ = result.out;
    if (result.exit_code != 0) return;
    for (const auto& [key, value] : sage::io::read_npz(dir_->file("out.npz"))) reference_[key] = value.tensor;
  }
  static void TearDownTestSuite() {
    if (worst_ >= 0) std::printf("largest difference to the reference: %.3g\n", worst_);
    delete model_;
    delete dir_;
  }
  void SetUp() override {
    SKIP_WITHOUT_PYTHON();
    ASSERT_FALSE(reference_.empty()) << "reference script failed:\n" << python_log_;
  }
  static const torch::Tensor& ref(const std::string& key) {
    auto it = reference_.find(key);
    if (it == reference_.end()) throw std::runtime_error("reference output missing: " + key);
    return it->second;
  }
  static sm::SageModelImpl& model() { return **model_; }
  // max_abs_diff, remembering the largest over the suite.
  static double diff(const torch::Tensor& a, const torch::Tensor& b) {
    double d = max_abs_diff(a, b);
    worst_ = std::max(worst_, d);
    return d;
  }

  static inline sage::test::TempDir* dir_ = nullptr;
  static inline sm::SageModel* model_ = nullptr;
  static inline std::map<std::string, torch::Tensor> inputs_, reference_;
  static inline std::string python_log_;
  static inline double worst_ = -1;
};

TEST_F(ModelParity, SineTableAndNoiseSchedule) {
  torch::Tensor pe = sm::sine_position_table(64, model().config().vqvae.width);
  // The reference computes in double precision, the released table (and ours) in float32.
  EXPECT_LT(max_abs_diff(pe, ref("ref.pe")), 1e-5);
  torch::Tensor ab = model().diffusion_upper->scheduler().alphas_cumprod();
  EXPECT_LT(max_abs_diff(ab, ref("ref.alphas_cumprod")), 1e-6);
}

TEST_F(ModelParity, VqvaeEncodeQuantizeDecode) {
  torch::NoGradGuard no_grad;
  for (const std::string part : {"upper", "lower"}) {
    sm::Vqvae vq = part == "upper" ? model().vqvae_upper : model().vqvae_lower;
    torch::Tensor z = vq->encode(inputs_.at("vq_" + part + ".x"), inputs_.at("vq.sparse"));
    EXPECT_LT(diff(z, ref("vq_" + part + ".z")), kTolerance) << part;
    sm::QuantizerOutput q = vq->quantize(z);
    EXPECT_TRUE(torch::equal(q.indices, ref("vq_" + part + ".indices"))) << part;
    EXPECT_LT(diff(q.zq, ref("vq_" + part + ".zq")), kTolerance) << part;
    EXPECT_LT(diff(q.commitment, ref("vq_" + part + ".commitment")), kTolerance) << part;
    EXPECT_EQ(q.contrastive.item<float>(), 0.0f);  // training only
    EXPECT_LT(diff(vq->decode(q.zq), ref("vq_" + part + ".recon")), kTolerance) << part;
    // forward() chains the same steps.
    sm::VqvaeOutput out = vq->forward(inputs_.at("vq_" + part + ".x"), inputs_.at("vq.sparse"));
    EXPECT_LT(diff(out.reconstruction, ref("vq_" + part + ".recon")), kTolerance);
    EXPECT_NEAR(out.vq_loss.item<double>(), ref("vq_" + part + ".commitment").mean().item<double>(),
                kTolerance);
  }
}

TEST_F(ModelParity, DenoisersAtSeveralTimesteps) {
  torch::NoGradGuard no_grad;
  torch::Tensor sparse = inputs_.at("den.sparse"), noisy = inputs_.at("den.noisy");
  torch::Tensor cond_u = model().diffusion_upper->condition(sparse);
  torch::Tensor cond_l = model().diffusion_lower->condition(sparse);
  for (int64_t t : kTimesteps) {
    torch::Tensor ts = torch::full({noisy.size(0)}, t, torch::kLong);
    torch::Tensor up = model().diffusion_upper->denoise(noisy, ts, cond_u);
    torch::Tensor low = model().diffusion_lower->denoise(noisy, ts, cond_l, inputs_.at("den.upper"));
    EXPECT_LT(diff(up, ref("den_upper.t" + std::to_string(t))), kTolerance) << t;
    EXPECT_LT(diff(low, ref("den_lower.t" + std::to_string(t))), kTolerance) << t;
  }
}

TEST_F(ModelParity, DdimSamplingAndDecoderWithGivenAndZeroNoise) {
  torch::NoGradGuard no_grad;
  torch::Tensor sparse = inputs_.at("pw.sparse");
  torch::Tensor up0 = inputs_.at("pw.start_upper"), low0 = inputs_.at("pw.start_lower");
  for (const std::string tag : {"pw", "pw0"}) {
    sm::WindowPrediction p =
        tag == "pw" ? model().predict_windows(sparse, up0, low0)
                    : model().predict_windows(sparse, torch::zeros_like(up0), torch::zeros_like(low0));
    EXPECT_LT(diff(p.upper_latent, ref(tag + ".upper")), kTolerance) << tag;
    EXPECT_LT(diff(p.lower_latent, ref(tag + ".lower")), kTolerance) << tag;
    EXPECT_LT(diff(p.motion, ref(tag + ".motion")), kTolerance) << tag;
  }
  // The feature-major file layout gives the same result.
  sm::WindowPrediction p = model().predict_windows(sage::data::sparse_to_feature_major(sparse), up0, low0);
  EXPECT_LT(diff(p.motion, ref("pw.motion")), kTolerance);
  // Options with init_noise_sigma 0 are the zero start, on the modules and the float32 engine.
  for (const std::string& backend : float32_backends()) {
    sm::InferenceOptions options = float32_options(backend);
    options.init_noise_sigma = 0.0;
    EXPECT_LT(diff(model().predict_windows(sparse, options).motion, ref("pw0.motion")), kTolerance)
        << backend;
  }
}

TEST_F(ModelParity, FullBodyDecoder) {
  torch::NoGradGuard no_grad;
  torch::Tensor out =
      model().decoder(inputs_.at("dec.upper"), inputs_.at("dec.lower"), inputs_.at("dec.sparse"));
  EXPECT_LT(diff(out, ref("dec.out")), kTolerance);
}

TEST_F(ModelParity, RefinerWithCarriedStateEqualsOnePass) {
  torch::NoGradGuard no_grad;
  torch::Tensor x = inputs_.at("ref.x");
  EXPECT_LT(diff(model().refiner(x).refined, ref("ref.out")), kTolerance);
  std::vector<torch::Tensor> chunks;
  torch::Tensor hidden;
  int64_t start = 0;
  for (int64_t length : {7, 1, 12, 10}) {
    sm::RefinerOutput out = model().refiner(x.narrow(1, start, length), hidden);
    chunks.push_back(out.refined);
    hidden = out.hidden;
    start += length;
  }
  EXPECT_LT(diff(torch::cat(chunks, 1), ref("ref.out")), kTolerance);
}

TEST_F(ModelParity, WholeSequenceAndStreamingOnlinePipeline) {
  torch::Tensor sparse = inputs_.at("seq.sparse");
  for (const std::string& backend : float32_backends()) {
    sm::InferenceOptions options = float32_options(backend);
    options.init_noise_sigma = 0.0;
    options.batch_size = 8;  // several batches of windows
    EXPECT_LT(diff(model().infer_sequence(sparse, options), ref("seq.out")), kTolerance) << backend;
    // Joint-major input is accepted as well.
    EXPECT_LT(
        diff(model().infer_sequence(sage::data::sparse_to_joint_major(sparse), options), ref("seq.out")),
        kTolerance)
        << backend;
    if (backend == "libtorch") continue;  // streaming runs on the engine alone
    sage::engine::Stream::Options stream_options;
    stream_options.refine = model().refines(options);
    sage::engine::Stream stream(model().engine_model(sage::engine::resolve_backend(backend, "backend")),
                                stream_options);
    const torch::Tensor frames = sage::test::stream_frames(stream, sparse, model().config().motion_dim());
    EXPECT_EQ(stream.frames(), sparse.size(0));
    EXPECT_LT(diff(frames, ref("seq.out")), kTolerance) << backend;
  }
}

}  // namespace
