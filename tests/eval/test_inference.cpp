// eval::InferenceModel: the engine built straight from the model file gives the LibTorch
// modules' whole-sequence inference, noise draws included.
#include <gtest/gtest.h>

#include "eval/inference.h"
#include "io/model_file.h"
#include "model/model_loading.h"
#include "../model/model_test_util.h"
#include "test_util.h"

namespace sage::eval {
namespace {

namespace sm = sage::model;

// A tiny model with random weights saved as a model file; `eta` > 0 draws DDIM step noise.
std::string tiny_model_file(const sage::test::TempDir& dir, double eta, sm::SageModel& model) {
  sm::ModelConfig config = sage::test::tiny_model_config();
  config.diffusion.eta = eta;
  model = sm::SageModel(config);
  sage::test::randomize_weights(*model, 5);
  model->eval();
  const std::string path = dir.file("tiny-" + std::to_string(eta) + ".sage");
  io::save_model_file(path, sm::model_file_of(*model));
  return path;
}

sm::InferenceOptions seeded(const std::string& backend, std::optional<bool> refine) {
  sm::InferenceOptions options;
  options.backend = backend;
  options.generator = sm::make_generator(7);
  options.init_noise_sigma = 0.5;  // noise that matters
  options.batch_size = 8;          // several batches of windows
  options.refine = refine;
  return options;
}

TEST(Inference, TheEngineGivesTheModulesSequenceWithTheirNoise) {
  sage::test::TempDir dir;
  sm::SageModel model(nullptr);
  InferenceModel engine(tiny_model_file(dir, 0.0, model), at::kCPU);
  torch::manual_seed(3);
  const at::Tensor sparse = torch::randn({30, engine.config().sparse_dim()});
  for (const std::optional<bool> refine : {std::optional<bool>(), std::optional<bool>(false)}) {
    const at::Tensor want = model->infer_sequence(sparse, seeded("libtorch", refine));
    const at::Tensor got = engine.infer_sequence(sparse, seeded("generic", refine));
    EXPECT_EQ(got.sizes(), want.sizes());
    EXPECT_LT(sage::test::max_abs_diff(got, want), 1e-4);
    // The reference itself, run from the file.
    EXPECT_LT(sage::test::max_abs_diff(engine.infer_sequence(sparse, seeded("libtorch", refine)), want),
              1e-6);
  }
  EXPECT_THROW(engine.infer_sequence(sparse, seeded("no-such-backend", {})), sage::Error);
  EXPECT_THROW(engine.infer_sequence(sparse.narrow(0, 0, 0), seeded("generic", {})), sage::Error);
}

// With eta > 0 the DDIM step noise is seeded from the generator batch by batch, as the modules'
// engine path seeds it.
TEST(Inference, StepNoiseIsSeededAsTheModulesSeedIt) {
  sage::test::TempDir dir;
  sm::SageModel model(nullptr);
  InferenceModel engine(tiny_model_file(dir, 0.5, model), at::kCPU);
  torch::manual_seed(4);
  const at::Tensor sparse = torch::randn({20, engine.config().sparse_dim()});
  const at::Tensor want = model->infer_sequence(sparse, seeded("generic", {}));
  EXPECT_LT(sage::test::max_abs_diff(engine.infer_sequence(sparse, seeded("generic", {})), want), 1e-4);
}

}  // namespace
}  // namespace sage::eval
