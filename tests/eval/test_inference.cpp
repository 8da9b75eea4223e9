// eval::InferenceModel: the engine built straight from the model file gives the LibTorch
// modules' whole-sequence inference, noise draws included.
#include <gtest/gtest.h>

#include <optional>

#include "eval/inference.h"
#include "io/model_file.h"
#include "model/model_loading.h"
#include "../model/model_test_util.h"
#include "test_util.h"

namespace sage::eval {
namespace {

namespace sm = sage::model;

// A tiny model with random weights, the same saved as a model file and loaded for inference, and
// a random sparse input; `eta` > 0 draws DDIM step noise.
struct TinyModel {
  TinyModel(double eta, int64_t frames) {
    sage::engine::ModelConfig config = sage::test::tiny_model_config();
    config.diffusion.eta = eta;
    model = sm::SageModel(config);
    sage::test::randomize_weights(*model, 5);
    model->eval();
    const std::string path = dir.file("tiny.sage");
    io::save_model_file(path, sm::model_file_of(*model));
    engine.emplace(path, at::kCPU);
    sparse = torch::randn({frames, config.sparse_dim()});
  }
  sage::test::TempDir dir;
  sm::SageModel model{nullptr};
  std::optional<InferenceModel> engine;
  at::Tensor sparse;
};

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
  TinyModel tiny(0.0, 30);
  for (const std::optional<bool> refine : {std::optional<bool>(), std::optional<bool>(false)}) {
    const at::Tensor want = tiny.model->infer_sequence(tiny.sparse, seeded("libtorch", refine));
    const at::Tensor got = tiny.engine->infer_sequence(tiny.sparse, seeded("generic", refine));
    EXPECT_EQ(got.sizes(), want.sizes());
    EXPECT_LT(sage::test::max_abs_diff(got, want), 1e-4);
    // The reference itself, run from the file.
    EXPECT_LT(
        sage::test::max_abs_diff(tiny.engine->infer_sequence(tiny.sparse, seeded("libtorch", refine)), want),
        1e-6);
  }
  EXPECT_THROW(tiny.engine->infer_sequence(tiny.sparse, seeded("no-such-backend", {})), sage::Error);
  EXPECT_THROW(tiny.engine->infer_sequence(tiny.sparse.narrow(0, 0, 0), seeded("generic", {})), sage::Error);
}

// With eta > 0 the DDIM step noise is seeded from the generator batch by batch, as the modules'
// engine path seeds it.
TEST(Inference, StepNoiseIsSeededAsTheModulesSeedIt) {
  TinyModel tiny(0.5, 20);
  const at::Tensor want = tiny.model->infer_sequence(tiny.sparse, seeded("generic", {}));
  EXPECT_LT(sage::test::max_abs_diff(tiny.engine->infer_sequence(tiny.sparse, seeded("generic", {})), want),
            1e-4);
}

}  // namespace
}  // namespace sage::eval
