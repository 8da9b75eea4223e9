// The assembled model against the released checkpoints' tensor list, and the presets.
#include <gtest/gtest.h>

#include <fstream>
#include <map>
#include <sstream>

#include "io/model_file.h"
#include "engine/config.h"
#include "model/model_loading.h"
#include "model/sage_model.h"
#include "sage/error.h"
#include "model_test_util.h"
#include "test_util.h"

namespace sm = sage::model;

namespace {

struct TsvEntry {
  std::vector<int64_t> shape;
  bool buffer = false;
};

// Lines "module<TAB>key<TAB>(a, b)<TAB>param|buffer"; '#' lines are comments.
std::map<std::string, TsvEntry> read_official_tsv(const std::string& path) {
  std::map<std::string, TsvEntry> out;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::string module, key, shape, kind;
    std::getline(fields, module, '\t');
    std::getline(fields, key, '\t');
    std::getline(fields, shape, '\t');
    std::getline(fields, kind, '\t');
    TsvEntry entry;
    entry.buffer = kind == "buffer";
    for (char& c : shape)
      if (c == '(' || c == ')' || c == ',') c = ' ';
    std::istringstream dims(shape);
    int64_t d;
    while (dims >> d) entry.shape.push_back(d);
    out[module + "." + key] = entry;
  }
  return out;
}

}  // namespace

TEST(ModelStructure, FullPresetMatchesOfficialStateDict) {
  const std::string tsv = std::string(SAGE_SHARED_DIR) + "/reference/sage_official_state_dict.tsv";
  if (!std::ifstream(tsv)) GTEST_SKIP() << tsv << " not available";
  auto official = read_official_tsv(tsv);
  ASSERT_EQ(official.size(), 692u);

  sm::SageModel model(sage::engine::load_model_config("sage"));
  std::map<std::string, TsvEntry> ours;
  int64_t parameters = 0;
  for (const auto& p : model->named_parameters()) {
    ours[p.key()] = {p.value().sizes().vec(), false};
    parameters += p.value().numel();
  }
  for (const auto& b : model->named_buffers()) ours[b.key()] = {b.value().sizes().vec(), true};

  EXPECT_EQ(parameters, 137345864);
  for (const auto& [name, entry] : official) {
    auto it = ours.find(name);
    if (it == ours.end()) {
      ADD_FAILURE() << "missing " << name;
      continue;
    }
    EXPECT_EQ(it->second.shape, entry.shape) << name;
    EXPECT_EQ(it->second.buffer, entry.buffer) << name;
  }
  for (const auto& [name, entry] : ours) EXPECT_TRUE(official.count(name)) << "extra " << name;
}

TEST(ModelConfig, PresetsRoundTripAndValidate) {
  for (const char* name : {"sage", "sage-small", "sage-small-fast"}) {
    sage::engine::ModelConfig config = sage::engine::load_model_config(name);
    EXPECT_EQ(config.name, name);
    EXPECT_FALSE(config.description.empty());
    sage::engine::ModelConfig again =
        sage::engine::parse_model_config(sage::engine::model_config_document(config), "doc");
    EXPECT_EQ(sage::engine::model_config_to_json(again), sage::engine::model_config_to_json(config));
  }
  // The released preset is the defaults.
  EXPECT_EQ(sage::engine::model_config_to_json(sage::engine::load_model_config("sage")),
            sage::engine::model_config_to_json(sage::engine::ModelConfig{}));
  // The size its description states.
  sm::SageModel small(sage::engine::load_model_config("sage-small"));
  int64_t parameters = 0;
  for (const auto& p : small->parameters()) parameters += p.numel();
  EXPECT_EQ(parameters, 13823944);
  // sage-small-fast: sage-small but for 3 blocks a DiT and 2 DDIM steps.
  sage::engine::ModelConfig fast = sage::engine::load_model_config("sage-small-fast");
  EXPECT_EQ(fast.diffusion.upper_layers, 3);
  EXPECT_EQ(fast.diffusion.lower_layers, 3);
  EXPECT_EQ(fast.diffusion.inference_steps, 2);
  sage::engine::ModelConfig as_fast = sage::engine::load_model_config("sage-small");
  as_fast.name = fast.name;
  as_fast.description = fast.description;
  as_fast.diffusion.upper_layers = as_fast.diffusion.lower_layers = 3;
  as_fast.diffusion.inference_steps = 2;
  EXPECT_EQ(sage::engine::model_config_to_json(as_fast), sage::engine::model_config_to_json(fast));
  sm::SageModel fast_model(fast);
  parameters = 0;
  for (const auto& p : fast_model->parameters()) parameters += p.numel();
  EXPECT_EQ(parameters, 11456968);
  // A bare "model" object and a path are accepted; "train" is ignored.
  EXPECT_EQ(sage::engine::parse_model_config(R"({"window": 10})", "x").window, 10);
  EXPECT_EQ(sage::engine::parse_model_config(R"({"model": {}, "train": {"lr": 1}})", "x").window, 20);
  EXPECT_EQ(sage::engine::load_model_config(sage::engine::find_preset("sage-small")).name, "sage-small");
}

TEST(ModelConfig, RejectsBadFieldsWithTheirName) {
  auto message = [](const std::string& text) {
    try {
      sage::engine::parse_model_config(text, "cfg.json");
    } catch (const sage::Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message(R"({"model": {"vqvae": {"widht": 3}}})").find("model.vqvae.widht: unknown key"),
            std::string::npos);
  EXPECT_NE(message(R"({"model": {"vqvae": {"heads": "4"}}})").find("model.vqvae.heads"), std::string::npos);
  EXPECT_NE(message(R"({"model": {"window": 7}})").find("model.window"), std::string::npos);
  EXPECT_NE(message(R"({"model": {"vqvae": {"latent_dim": 100}}})").find("cfg.json"), std::string::npos);
  EXPECT_NE(message(R"({"model": {"refiner": {"on_by_default": 1}}})")
                .find("model.refiner.on_by_default: expected true or false, got an integer"),
            std::string::npos);
  EXPECT_NE(message("{oops").find("invalid JSON"), std::string::npos);
  EXPECT_EQ(message(R"({"model": {"smoothing": {"joint_weights": [0.5, 1]}}})"),
            "cfg.json: model.smoothing.joint_weights: expected 22 weights (one per joint) or none, got 2");
  EXPECT_NE(message(R"({"model": {"smoothing": {"joint_weights": [0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, )"
                    R"(1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]}}})")
                .find("model.smoothing.joint_weights[0]: expected a weight in (0, 1]"),
            std::string::npos);
  EXPECT_NE(message(R"({"model": {"smoothing": {"joint_weights": ["a"]}}})")
                .find("model.smoothing.joint_weights[0]: expected a number, got a string"),
            std::string::npos);
  EXPECT_THROW(sage::engine::find_preset("no-such-preset"), sage::Error);
  // Sizes no real model has fail before anything is sized by them.
  EXPECT_EQ(message(R"({"model": {"diffusion": {"train_steps": 1000000000000}}})"),
            "cfg.json: model.diffusion.train_steps: 1000000000000 is beyond the limit of 100000");
  EXPECT_NE(
      message(R"({"model": {"decoder": {"width": 1048576, "heads": 4}}})").find("beyond the limit of 16384"),
      std::string::npos);
  // Sampling settings within what a real model needs: 1000 DDIM steps made 60 frames take 90 s,
  // a noise of 1e308 made every output NaN.
  EXPECT_EQ(
      message(R"({"model": {"diffusion": {"inference_steps": 1000}}})"),
      "cfg.json: model.diffusion.inference_steps: 1000 is beyond the limit of 50 (the paper samples with 5)");
  EXPECT_EQ(message(R"({"model": {"diffusion": {"inference_steps": 50}}})"), "no error");
  EXPECT_EQ(message(R"({"model": {"diffusion": {"init_noise_sigma": 1e308}}})"),
            "cfg.json: model.diffusion.init_noise_sigma: expected a value in [0, 10] (the paper samples with "
            "0.01), got 1e+308");
  EXPECT_EQ(message(R"({"model": {"diffusion": {"eta": 2}}})"),
            "cfg.json: model.diffusion.eta: expected a value in [0, 1] (0: DDIM, 1: DDPM's noise), got 2");
  EXPECT_EQ(message(R"({"model": {"diffusion": {"beta_end": 1e300}}})"),
            "cfg.json: model.diffusion: expected 0 < beta_start <= beta_end < 1");
}

TEST(ModelConfig, InferenceStepsOverrideKeepsOrReplacesAndIsValidated) {
  sage::engine::ModelConfig config = sage::engine::load_model_config("sage-small");
  config.override_inference_steps(0, "--steps");  // 0: the model's own
  EXPECT_EQ(config.diffusion.inference_steps, 5);
  config.override_inference_steps(2, "--steps");
  EXPECT_EQ(config.diffusion.inference_steps, 2);
  try {
    config.override_inference_steps(config.diffusion.train_steps + 1, "--steps");
    ADD_FAILURE() << "more steps than the schedule has were accepted";
  } catch (const sage::Error& e) {
    EXPECT_EQ(std::string(e.what()).rfind("--steps: ", 0), 0u) << e.what();
    EXPECT_NE(std::string(e.what()).find("inference_steps <= train_steps"), std::string::npos) << e.what();
  }
}

TEST(ModelConfig, TheRefinerRunsAsTheModelSaysUnlessTold) {
  sage::engine::ModelConfig config = sage::test::tiny_model_config();
  EXPECT_TRUE(config.refiner.on_by_default);
  config.refiner.on_by_default = false;
  const sage::engine::ModelConfig again =
      sage::engine::parse_model_config(sage::engine::model_config_document(config), "doc");
  EXPECT_FALSE(again.refiner.on_by_default);
  sm::SageModel model(again);
  sage::test::randomize_weights(*model, 4);
  model->eval();
  torch::manual_seed(2);
  const torch::Tensor sparse = torch::randn({12, again.sparse_dim()});
  sm::InferenceOptions options;
  options.init_noise_sigma = 0.0;
  options.backend = "generic";  // float32: a stream's frames equal the batched ones to rounding
  EXPECT_FALSE(model->refines(options));
  const torch::Tensor unrefined = model->infer_unrefined(sparse, options);
  EXPECT_TRUE(torch::equal(model->infer_sequence(sparse, options), unrefined));
  options.refine = true;  // told: the refiner runs (random weights: the frames change)
  EXPECT_TRUE(model->refines(options));
  EXPECT_GT((model->infer_sequence(sparse, options) - unrefined).abs().max().item<double>(), 1e-4);
  // Streaming follows the same choice.
  options.refine.reset();
  sage::engine::Stream::Options stream_options;
  stream_options.refine = model->refines(options);
  sage::engine::Stream stream(model->engine_model(sage::engine::Backend::Generic), stream_options);
  const torch::Tensor last = sage::test::stream_frames(stream, sparse, again.motion_dim())[-1];
  EXPECT_LT((last - unrefined[-1]).abs().max().item<double>(), 1e-4);
}

// The output smoothing runs after the refiner in whole sequences and streams alike, on the
// joints the configuration names; InferenceOptions::smooth = false gives the network's frames.
TEST(ModelConfig, TheOutputSmoothingFollowsTheConfiguration) {
  sage::engine::ModelConfig config = sage::test::tiny_model_config();
  EXPECT_TRUE(config.smoothing.joint_weights.empty());  // the released pipeline: none
  config.smoothing.joint_weights.assign(size_t(config.joints), 1.0);
  config.smoothing.joint_weights[0] = 0.5;
  config.smoothing.joint_weights[4] = 0.25;
  const sage::engine::ModelConfig again =
      sage::engine::parse_model_config(sage::engine::model_config_document(config), "doc");
  EXPECT_EQ(again.smoothing.joint_weights, config.smoothing.joint_weights);
  sm::SageModel model(again);
  sage::test::randomize_weights(*model, 4);
  model->eval();
  torch::manual_seed(3);
  const torch::Tensor sparse = torch::randn({12, again.sparse_dim()});
  sm::InferenceOptions options;
  options.init_noise_sigma = 0.0;
  options.backend = "generic";
  options.refine = true;
  sm::InferenceOptions raw = options;
  raw.smooth = false;
  const torch::Tensor unsmoothed = model->infer_sequence(sparse, raw);
  const torch::Tensor smoothed = model->infer_sequence(sparse, options);
  // The recursion by hand: y_0 = x_0, y_t = w x_t + (1 - w) y_{t-1}, per joint.
  torch::Tensor expected = unsmoothed.clone();
  for (int64_t t = 1; t < expected.size(0); ++t)
    for (auto [joint, w] : {std::pair<int64_t, double>{0, 0.5}, {4, 0.25}}) {
      auto value = expected[t].narrow(0, joint * 6, 6);
      value.copy_(w * unsmoothed[t].narrow(0, joint * 6, 6) +
                  (1 - w) * expected[t - 1].narrow(0, joint * 6, 6));
    }
  EXPECT_LT((smoothed - expected).abs().max().item<double>(), 1e-6);
  EXPECT_GT((smoothed - unsmoothed).abs().max().item<double>(), 1e-3);
  sage::engine::Stream stream(model->engine_model(sage::engine::Backend::Generic), {});
  const torch::Tensor streamed = sage::test::stream_frames(stream, sparse, again.motion_dim());
  for (int64_t t = 0; t < sparse.size(0); ++t)
    ASSERT_LT((streamed[t] - smoothed[t]).abs().max().item<double>(), 1e-4) << "frame " << t;
  stream.reset();
  EXPECT_LT((sage::test::stream_frames(stream, sparse.narrow(0, 0, 1), again.motion_dim())[0] - smoothed[0])
                .abs()
                .max()
                .item<double>(),
            1e-4);
}

TEST(ModelLoading, ModelFileRoundTripGivesTheSameModel) {
  sm::SageModel model(sage::test::tiny_model_config());
  sage::test::randomize_weights(*model, 4);
  model->eval();
  sage::test::TempDir dir;
  const std::string path = dir.file("tiny.sage");
  sage::io::save_model_file(path, sm::model_file_of(*model, R"({"source": "test"})"));
  sm::SageModel loaded = sm::load_sage_model(path, torch::kCPU);
  EXPECT_FALSE(loaded->is_training());
  EXPECT_EQ(sage::engine::model_config_to_json(loaded->config()),
            sage::engine::model_config_to_json(model->config()));
  sm::InferenceOptions options;
  options.init_noise_sigma = 0.0;
  torch::Tensor sparse = torch::randn({5, 54});
  EXPECT_TRUE(torch::equal(loaded->infer_sequence(sparse, options), model->infer_sequence(sparse, options)));

  // A file whose tensors do not fit its configuration fails clearly.
  sage::io::ModelFile wrong = sm::model_file_of(*model);
  wrong.config_json = sage::engine::model_config_document(sage::engine::load_model_config("sage-small"));
  EXPECT_THROW(sm::sage_model_from_file(wrong, torch::kCPU, "wrong.sage"), sage::Error);
}
