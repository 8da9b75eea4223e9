// The training stages end to end on tiny synthetic data: every stage's loss falls, logs and
// weights are written, an interrupted stage resumes exactly where it stopped, and settings come
// from the preset's "train" object with command-line overrides.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <numeric>
#include <set>
#include <sstream>

#include "engine/backend.h"
#include "core/files.h"
#include "io/model_file.h"
#include "engine/config.h"
#include "model/sage_model.h"
#include "model/state_dict.h"
#include "sage/error.h"
#include "test_util.h"
#include "data/augment.h"
#include "data/features.h"
#include "data/sequence.h"
#include "train/dataset.h"
#include "train/train_config.h"
#include "train/trainer.h"
#include "train_fixtures.h"

namespace sage::train {
namespace {

namespace fs = std::filesystem;
using sage::test::TempDir;

double mean_of(const std::vector<double>& v, size_t begin, size_t count) {
  return std::accumulate(v.begin() + begin, v.begin() + begin + count, 0.0) / double(count);
}

// One `train all` on the tiny preset, shared by the tests below.
class TrainRun : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir();
    test::write_training_data(dir_->file("data"));
    preset_ = test::write_tiny_preset(dir_->path());
    results_ = new std::vector<StageResult>(train_all(options("run")));
  }
  static void TearDownTestSuite() {
    delete results_;
    delete dir_;
  }
  static RunOptions options(const std::string& run) {
    RunOptions o;
    o.run_dir = dir_->file(run);
    o.data_dir = dir_->file("data");
    o.config = preset_;
    o.quiet = true;
    o.data_note = "synthetic test data";
    return o;
  }
  // A new run folder holding copies of the finished stages of the shared run.
  static RunOptions copy_run(const std::string& name, const std::vector<Stage>& stages) {
    RunOptions o = options(name);
    fs::create_directories(o.run_dir);
    fs::copy_file(dir_->file("run/config.json"), o.run_dir + "/config.json");
    for (Stage s : stages) {
      fs::create_directories(o.run_dir + "/" + stage_name(s));
      fs::copy_file(dir_->file("run/" + stage_name(s) + "/weights.sage"),
                    o.run_dir + "/" + stage_name(s) + "/weights.sage");
    }
    return o;
  }
  // Trains `stage` straight through and, in another folder, stopped after `stop_after` steps
  // then resumed: the resumed steps must repeat the uninterrupted ones.
  static void expect_exact_resume(Stage stage, const std::vector<Stage>& before, int64_t stop_after) {
    const std::string tag = stage_name(stage) + "_" + std::to_string(stop_after);
    StageResult straight = train_stage(stage, copy_run("straight_" + tag, before));
    RunOptions o = copy_run("resumed_" + tag, before);
    o.stop_after_steps = stop_after;
    StageResult first = train_stage(stage, o);
    ASSERT_TRUE(first.interrupted);
    ASSERT_EQ(first.step_losses.size(), size_t(stop_after));
    o.stop_after_steps = -1;
    o.resume = true;
    StageResult rest = train_stage(stage, o);
    EXPECT_FALSE(rest.interrupted);
    ASSERT_EQ(first.step_losses.size() + rest.step_losses.size(), straight.step_losses.size());
    for (size_t i = 0; i < rest.step_losses.size(); ++i)
      EXPECT_NEAR(rest.step_losses[i], straight.step_losses[size_t(stop_after) + i], 1e-6)
          << stage_name(stage) << " step " << stop_after + int64_t(i);
    // The same weights ship (the refiner ships its best epoch, which may be its start).
    EXPECT_EQ(straight.last_epoch["epoch"], rest.last_epoch["epoch"]);
    if (straight.last_epoch.contains("train_total")) {
      EXPECT_NEAR(straight.last_epoch["train_total"].get<double>(),
                  rest.last_epoch["train_total"].get<double>(), 1e-6);
    }
  }

  static TempDir* dir_;
  static std::string preset_;
  static std::vector<StageResult>* results_;
};

TempDir* TrainRun::dir_ = nullptr;
std::string TrainRun::preset_;
std::vector<StageResult>* TrainRun::results_ = nullptr;

TEST_F(TrainRun, EveryStageRunsAndItsLossFalls) {
  ASSERT_EQ(results_->size(), all_stages().size());
  for (const StageResult& r : *results_) {
    SCOPED_TRACE(stage_name(r.stage));
    EXPECT_FALSE(r.interrupted);
    EXPECT_EQ(r.epochs_run, 3);
    const auto& losses = r.step_losses;
    ASSERT_GE(losses.size(), 12u);
    for (double l : losses) EXPECT_TRUE(std::isfinite(l));
    EXPECT_LT(mean_of(losses, losses.size() - 3, 3), mean_of(losses, 0, 3));
    EXPECT_TRUE(r.last_epoch.contains("val_total")) << r.last_epoch.dump();
  }
}

TEST_F(TrainRun, WritesLogsCurvesWeightsAndTheModelFile) {
  for (Stage s : all_stages()) {
    const std::string d = dir_->file("run/" + stage_name(s));
    for (const char* f : {"log.csv", "log.jsonl", "loss.png", "weights.sage", "checkpoint.pt"})
      EXPECT_TRUE(fs::is_regular_file(d + "/" + f)) << d << "/" << f;
    const std::string csv = read_file(d + "/log.csv");
    // header + 3 epochs; the refiner also scores its starting weights (epoch 0).
    EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), s == Stage::Refiner ? 5 : 4) << csv;
  }
  // The decoder and refiner stages carry the evaluation metrics.
  for (size_t i : {4u, 5u}) {
    const auto& last = (*results_)[i].last_epoch;
    for (const char* key : {"mpjre", "mpjpe", "mpjve", "handpe", "upperpe", "lowerpe", "rootpe"}) {
      ASSERT_TRUE(last.contains(key)) << last.dump();
      EXPECT_GT(last[key].get<double>(), 0.0);
    }
    EXPECT_TRUE(fs::is_regular_file(dir_->file("run/" + stage_name((*results_)[i].stage) + "/metrics.png")));
  }
  // The finished model against its two references, by the same evaluation.
  auto references = nlohmann::json::parse(read_file(dir_->file("run/metrics.json")));
  for (const char* kind :
       {"model", "without_refiner", "mean_training_pose", "decoder_on_true_latents", "vqvae_reconstruction"})
    EXPECT_GT(references[kind]["mpjpe"].get<double>(), 0.0) << kind;
  // Three different predictions of the same sequences.
  EXPECT_NE(references["decoder_on_true_latents"]["mpjpe"].get<double>(),
            references["without_refiner"]["mpjpe"].get<double>());
  EXPECT_NE(references["decoder_on_true_latents"]["mpjpe"].get<double>(),
            references["vqvae_reconstruction"]["mpjpe"].get<double>());
  EXPECT_EQ(references["sequences"].size(), 2u);
  EXPECT_DOUBLE_EQ(references["without_refiner"]["mpjpe"].get<double>(),
                   (*results_)[4].last_epoch["mpjpe"].get<double>());
  EXPECT_DOUBLE_EQ(references["model"]["mpjpe"].get<double>(),
                   (*results_)[5].last_epoch["mpjpe"].get<double>());
  io::ModelFile file = io::load_model_file(dir_->file("run/model.sage"));
  EXPECT_EQ(engine::parse_model_config(file.config_json, "model.sage").window, 8);
  auto meta = nlohmann::json::parse(file.meta_json);
  EXPECT_EQ(meta["license"], "synthetic test data");
  EXPECT_EQ(meta["training_data"]["sequences"], 4);
  // Every tensor of every module (stored in half precision, read back as float32).
  model::SageModel reference(engine::parse_model_config(file.config_json, "model.sage"));
  EXPECT_EQ(file.tensors.size(), model::named_state(*reference).size());
  for (const auto& [name, tensor] : file.tensors)
    if (tensor.is_floating_point()) {
      EXPECT_EQ(tensor.scalar_type(), torch::kFloat) << name;
    }
}

TEST_F(TrainRun, TheRefinerShipsItsBestEpochOrNone) {
  const std::string d = dir_->file("run/refiner");
  std::vector<nlohmann::json> records;
  std::istringstream log(read_file(d + "/log.jsonl"));
  for (std::string line; std::getline(log, line);)
    if (!line.empty()) records.push_back(nlohmann::json::parse(line));
  ASSERT_EQ(records.size(), 4u);
  // Epoch 0 is the identity start: the pipeline's own output, scored by its MPJVE.
  EXPECT_EQ(records[0]["epoch"], 0);
  EXPECT_DOUBLE_EQ(records[0]["score"].get<double>(), records[0]["mpjve"].get<double>());
  EXPECT_DOUBLE_EQ(records[0]["mpjpe"].get<double>(), (*results_)[4].last_epoch["mpjpe"].get<double>());
  // Shipped: the lowest score; a record over the MPJPE budget is never chosen.
  const nlohmann::json* best = &records[0];
  for (const auto& r : records) {
    if (r["mpjpe"].get<double>() > records[0]["mpjpe"].get<double>() + 0.1) {
      EXPECT_GT(r["score"].get<double>(), 1e300) << r.dump();
    }
    if (r["score"].get<double>() < (*best)["score"].get<double>()) best = &r;
  }
  // Nor one smoothing less than the start: its jitter no higher.
  for (const auto& r : records) {
    if (r["pred_jitter"].get<double>() > records[0]["pred_jitter"].get<double>()) {
      EXPECT_GT(r["score"].get<double>(), 1e300) << r.dump();
    }
  }
  const auto& shipped = (*results_)[5].last_epoch;
  EXPECT_EQ(shipped["epoch"], (*best)["epoch"]);
  // The model runs the refiner by default only where an epoch of it was chosen.
  const engine::ModelConfig config =
      engine::parse_model_config(io::load_model_file(dir_->file("run/model.sage")).config_json, "model.sage");
  EXPECT_EQ(config.refiner.on_by_default, (*best)["epoch"].get<int64_t>() != 0);
  auto meta = nlohmann::json::parse(io::load_model_file(d + "/weights.sage").meta_json);
  EXPECT_EQ(meta["last_epoch"]["epoch"], (*best)["epoch"]);
  // The shipped weights are those kept as the best.
  auto weights = io::load_model_file(d + "/weights.sage").tensors;
  auto kept = io::load_model_file(d + "/best.sage").tensors;
  ASSERT_EQ(weights.size(), kept.size());
  for (size_t i = 0; i < weights.size(); ++i)
    EXPECT_TRUE(at::equal(weights[i].second, kept[i].second)) << weights[i].first;
}

TEST_F(TrainRun, TimedStepsRepeatTheLoopsSteps) {
  // The benchmark's steps are the loop's: same batches, noise and optimizer, same losses.
  const auto& trained = (*results_)[0].step_losses;  // vqvae-upper, the run's precision
  StepTimes timed = time_training_steps(Stage::VqvaeUpper, copy_run("timed", {}), 0, 1, 3);
  ASSERT_EQ(timed.losses.size(), 3u);
  ASSERT_EQ(timed.seconds.size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_NEAR(timed.losses[i], trained[i + 1], 1e-6) << i;
    EXPECT_GT(timed.seconds[i], 0.0);
  }
  EXPECT_NE(timed.precision.find("precision:"), std::string::npos);
}

TEST_F(TrainRun, Bf16StepsFollowTheFloat32Ones) {
  if (!engine::backend_available(engine::Backend::Avx512Bf16)) GTEST_SKIP() << "no AVX512-BF16 on this CPU";
  // From the same start, the first steps' losses of both precisions stay close (the products
  // round to 8 bits of mantissa) but are not the same numbers: bf16 is really on.
  for (Stage stage : {Stage::VqvaeUpper, Stage::DiffusionUpper}) {
    SCOPED_TRACE(stage_name(stage));
    const std::vector<Stage> before =
        stage == Stage::VqvaeUpper ? std::vector<Stage>{} : std::vector<Stage>{Stage::VqvaeUpper};
    RunOptions o = copy_run("precision_" + stage_name(stage), before);
    o.overrides = {"precision=fp32"};
    StepTimes fp32 = time_training_steps(stage, o, 0, 0, 4);
    o.overrides = {"precision=bf16"};
    StepTimes bf16 = time_training_steps(stage, o, 0, 0, 4);
    EXPECT_NE(bf16.precision, fp32.precision);
    double largest = 0;
    bool differ = false;
    for (size_t i = 0; i < 4; ++i) {
      largest = std::max(largest, std::abs(bf16.losses[i] / fp32.losses[i] - 1));
      differ = differ || bf16.losses[i] != fp32.losses[i];
    }
    EXPECT_LT(largest, 0.05);
    EXPECT_TRUE(differ);
  }
}

TEST_F(TrainRun, ResumingRepeatsTheUninterruptedStepsMidEpoch) {
  expect_exact_resume(Stage::VqvaeUpper, {}, 3);
}

TEST_F(TrainRun, ResumingRepeatsTheUninterruptedStepsAtAnEpochBoundary) {
  expect_exact_resume(Stage::DiffusionLower, {Stage::VqvaeLower, Stage::DiffusionUpper}, 4);
}

TEST_F(TrainRun, ResumingRepeatsTheDecoderThroughItsPhaseSwitch) {
  expect_exact_resume(Stage::Decoder, {Stage::DiffusionUpper, Stage::DiffusionLower}, 9);
}

TEST_F(TrainRun, ResumingRepeatsTheRefiner) {
  expect_exact_resume(Stage::Refiner, {Stage::VqvaeUpper, Stage::VqvaeLower, Stage::Decoder}, 5);
}

TEST_F(TrainRun, InterruptFlagSavesACheckpointAndStops) {
  RunOptions o = copy_run("interrupted", {});
  interrupt_flag().store(true);
  StageResult r = train_stage(Stage::VqvaeLower, o);
  interrupt_flag().store(false);
  EXPECT_TRUE(r.interrupted);
  EXPECT_EQ(r.step_losses.size(), 1u);
  EXPECT_TRUE(fs::is_regular_file(o.run_dir + "/vqvae-lower/checkpoint.pt"));
  EXPECT_FALSE(fs::exists(o.run_dir + "/vqvae-lower/weights.sage"));
  // Without --resume an existing checkpoint is never overwritten.
  try {
    train_stage(Stage::VqvaeLower, o);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("--resume"), std::string::npos) << e.what();
  }
}

TEST_F(TrainRun, ALaterStageNamesTheStageItNeeds) {
  RunOptions o = copy_run("missing", {Stage::VqvaeUpper});
  try {
    train_stage(Stage::DiffusionLower, o);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("sage train vqvae --part lower"), std::string::npos) << e.what();
  }
}

TEST_F(TrainRun, ResumeRefusesAnEditedCheckpointAndAnEmptyFolder) {
  RunOptions o = copy_run("edited", {});
  o.stop_after_steps = 1;
  ASSERT_TRUE(train_stage(Stage::VqvaeLower, o).interrupted);
  const std::string checkpoint = o.run_dir + "/vqvae-lower/checkpoint.pt";
  // One byte changed in the middle of the largest entry's data (a weight or optimizer tensor).
  std::string bytes = read_file(checkpoint);
  size_t best_begin = 0, best_length = 0;
  for (size_t at = bytes.find("PK\x03\x04"); at != std::string::npos;) {
    const size_t next = bytes.find("PK\x03\x04", at + 4);
    const size_t end = next == std::string::npos ? bytes.find("PK\x01\x02") : next;
    if (end - at > best_length) best_begin = at, best_length = end - at;
    at = next;
  }
  ASSERT_GT(best_length, 1000u);
  bytes[best_begin + best_length / 2] ^= 0x10;
  test::write_bytes(checkpoint, bytes);
  o.stop_after_steps = -1;
  o.resume = true;
  try {
    train_stage(Stage::VqvaeLower, o);
    FAIL() << "an edited checkpoint was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(checkpoint + "["), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("CRC mismatch"), std::string::npos) << e.what();
  }
  // --resume of a folder that holds no run says so instead of starting afresh.
  RunOptions empty = options("never_started");
  empty.resume = true;
  try {
    train_stage(Stage::VqvaeUpper, empty);
    FAIL() << "resumed a run that never started";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("nothing to resume"), std::string::npos) << e.what();
  }
}

TEST_F(TrainRun, ANonFiniteLossStopsTrainingWithTheWeightsUntouched) {
  RunOptions o = copy_run("diverging", {});
  o.overrides = {"vqvae.lr=1e30"};  // the first step throws every weight to +-1e30
  try {
    train_stage(Stage::VqvaeLower, o);
    FAIL() << "training went on with a non-finite loss";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("vqvae-lower epoch 1 step "), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("training stopped before this step changed the weights"),
              std::string::npos)
        << e.what();
  }
  EXPECT_FALSE(fs::exists(o.run_dir + "/vqvae-lower/weights.sage"));
}

TEST_F(TrainRun, ResumeSkipsAFinishedStage) {
  RunOptions o = options("run");
  o.resume = true;
  StageResult r = train_stage(Stage::VqvaeUpper, o);
  EXPECT_TRUE(r.already_done);
  EXPECT_TRUE(r.step_losses.empty());
}

TEST_F(TrainRun, AnInitModelStartsTheStagesAndStandsInForTheUntrained) {
  const std::string init = dir_->file("run/model.sage");
  // Left out without a model to take them from, stages cannot be skipped.
  RunOptions bare = options("no_init");
  bare.stages = {Stage::Refiner};
  try {
    train_all(bare);
    FAIL() << "trained a refiner on untrained stages";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("--stages: vqvae-upper is left out"), std::string::npos) << e.what();
  }
  // Only the refiner, from the shipped model: the other networks ship as they were.
  RunOptions o = options("fine_tuned");
  o.init_model = init;
  o.stages = {Stage::Refiner};
  o.overrides = {"refiner.epochs=1"};
  std::vector<StageResult> results = train_all(o);
  ASSERT_EQ(results.size(), 1u);
  EXPECT_EQ(results[0].stage, Stage::Refiner);
  EXPECT_FALSE(fs::exists(o.run_dir + "/decoder"));
  io::ModelFile before = io::load_model_file(init);
  io::ModelFile after = io::load_model_file(o.run_dir + "/model.sage");
  ASSERT_EQ(before.tensors.size(), after.tensors.size());
  size_t kept = 0;
  for (size_t i = 0; i < after.tensors.size(); ++i) {
    ASSERT_EQ(before.tensors[i].first, after.tensors[i].first);
    if (after.tensors[i].first.rfind("refiner.", 0) == 0) continue;
    EXPECT_TRUE(at::equal(before.tensors[i].second, after.tensors[i].second)) << after.tensors[i].first;
    ++kept;
  }
  EXPECT_GT(kept, 100u);
  auto meta = nlohmann::json::parse(after.meta_json);
  EXPECT_EQ(meta["initialised_from"], fs::absolute(init).lexically_normal().string());
  EXPECT_FALSE(nlohmann::json::parse(after.config_json).contains("init_model"));
  // The run remembers its model: a later stage command needs no --init, a different one fails.
  auto config = nlohmann::json::parse(read_file(o.run_dir + "/config.json"));
  EXPECT_EQ(config["init_model"], meta["initialised_from"]);
  RunOptions other = options("fine_tuned");
  other.init_model = dir_->file("run/decoder/weights.sage");
  other.resume = true;
  try {
    train_stage(Stage::Decoder, other);
    FAIL() << "a second init model was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("this run started from"), std::string::npos) << e.what();
  }
  // A single stage trains from the model's weights: its first loss is lower than the fresh
  // network's of the shared run (same seed, batches and initialisation otherwise).
  RunOptions decoder = options("decoder_from_init");
  decoder.init_model = init;
  decoder.overrides = {"decoder.epochs=1"};
  StageResult tuned = train_stage(Stage::Decoder, decoder);
  ASSERT_FALSE(tuned.step_losses.empty());
  EXPECT_LT(tuned.step_losses.front(), (*results_)[4].step_losses.front());
}

// --fresh retrains a stage from scratch inside a fine-tune: its network starts from the seed's
// initialisation, not the init model's (another seed than the model's run, at a learning rate too
// small to move a weight: its tensors differ from the model's); the others are the model's. A
// fresh stage the call does not train is refused.
TEST_F(TrainRun, AFreshStageStartsFromScratchInsideAFineTune) {
  const std::string init = dir_->file("run/model.sage");
  RunOptions o = options("fresh_refiner");
  o.init_model = init;
  o.stages = {Stage::Refiner};
  o.fresh = {Stage::Refiner};
  o.seed = 12345;
  o.overrides = {"refiner.epochs=1", "refiner.lr=1e-30"};
  train_all(o);
  io::ModelFile before = io::load_model_file(init);
  io::ModelFile after = io::load_model_file(o.run_dir + "/model.sage");
  ASSERT_EQ(before.tensors.size(), after.tensors.size());
  size_t fresh = 0, kept = 0;
  for (size_t i = 0; i < after.tensors.size(); ++i) {
    const auto& [name, tensor] = after.tensors[i];
    const bool same = at::equal(before.tensors[i].second, tensor);
    if (name.rfind("refiner.", 0) == 0) {
      fresh += !same || tensor.abs().max().item<float>() == 0.0f;  // zero-initialised tensors agree
    } else {
      EXPECT_TRUE(same) << name;
      ++kept;
    }
  }
  EXPECT_GT(kept, 100u);
  EXPECT_GT(fresh, 3u);
  EXPECT_EQ(nlohmann::json::parse(read_file(o.run_dir + "/config.json"))["fresh_stages"],
            nlohmann::json::array({"refiner"}));

  RunOptions wrong = options("fresh_untrained");
  wrong.init_model = init;
  wrong.stages = {Stage::Refiner};
  wrong.fresh = {Stage::Decoder};
  try {
    train_all(wrong);
    FAIL() << "a fresh stage that this call does not train was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("--fresh"), std::string::npos) << e.what();
  }
}

// A run whose preset widens the network of the stage it trains (here the decoder) starts that
// network fresh and takes every other one from the init model; widening one it does not train
// is refused, naming the module.
TEST_F(TrainRun, AResizedNetworkOfATrainedStageStartsFreshFromTheInitModel) {
  const std::string init = dir_->file("run/model.sage");
  auto write_preset = [&](const std::string& name, const char* part) {
    nlohmann::json preset = test::tiny_preset();
    preset["model"][part]["width"] = 2 * preset["model"][part]["width"].get<int>();
    const std::string path = dir_->file(name);
    std::ofstream(path) << preset.dump(1);
    return path;
  };
  RunOptions o = options("wide_decoder");
  o.config = write_preset("wide_decoder.json", "decoder");
  o.init_model = init;
  o.stages = {Stage::Decoder};
  o.overrides = {"decoder.epochs=1", "decoder.decoder_only_epochs=1"};
  train_all(o);
  io::ModelFile before = io::load_model_file(init);
  io::ModelFile after = io::load_model_file(o.run_dir + "/model.sage");
  std::map<std::string, at::Tensor> old;
  for (const auto& [name, tensor] : before.tensors) old.emplace(name, tensor);
  size_t kept = 0, resized = 0;
  for (const auto& [name, tensor] : after.tensors) {
    ASSERT_TRUE(old.count(name)) << name;
    if (name.rfind("decoder.", 0) == 0) {
      resized += tensor.sizes() != old.at(name).sizes();
      continue;
    }
    EXPECT_TRUE(at::equal(old.at(name), tensor)) << name;
    ++kept;
  }
  EXPECT_GT(kept, 100u);
  EXPECT_GT(resized, 5u);
  EXPECT_EQ(engine::parse_model_config(after.config_json, "model.sage").decoder.width, 32);

  RunOptions wrong = options("wide_vqvae");
  wrong.config = write_preset("wide_vqvae.json", "vqvae");
  wrong.init_model = init;
  wrong.stages = {Stage::Decoder};
  try {
    train_all(wrong);
    FAIL() << "a VQ-VAE of other sizes was taken from the init model";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("(vqvae_upper)"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("mis-shaped"), std::string::npos) << e.what();
  }
}

// A preset that deepens the network a stage trains (here the upper DiT, 2 blocks where the init
// model has 1) starts it from the tensors both have: at a learning rate too small to move a weight
// (1e-30) they come out as the init model's,
// the new block is there, and the networks the run does not train are the init model's.
TEST_F(TrainRun, ADeeperNetworkStartsFromTheBlocksTheInitModelHas) {
  const std::string init = dir_->file("run/model.sage");
  nlohmann::json preset = test::tiny_preset();
  preset["model"]["diffusion"]["upper_layers"] = 2;
  RunOptions o = options("deep_upper");
  o.config = dir_->file("deep_upper.json");
  std::ofstream(o.config) << preset.dump(1);
  o.init_model = init;
  o.stages = {Stage::DiffusionUpper};
  o.overrides = {"diffusion_upper.epochs=1", "diffusion_upper.lr=1e-30"};
  train_all(o);
  std::map<std::string, at::Tensor> old;
  for (const auto& [name, tensor] : io::load_model_file(init).tensors) old.emplace(name, tensor);
  size_t taken = 0, added = 0;
  for (const auto& [name, tensor] : io::load_model_file(o.run_dir + "/model.sage").tensors) {
    if (name.rfind("diffusion_upper.denoiser_upper.blocks.1.", 0) == 0) {
      EXPECT_FALSE(old.count(name)) << name;
      ++added;
      continue;
    }
    ASSERT_TRUE(old.count(name)) << name;
    EXPECT_TRUE(at::allclose(old.at(name), tensor, /*rtol=*/0, /*atol=*/1e-6)) << name;
    taken += name.rfind("diffusion_upper.", 0) == 0;
  }
  EXPECT_GT(taken, 20u);
  EXPECT_GT(added, 5u);
}

TEST_F(TrainRun, EncodedLatentEpochsTrainTheDecoderWithoutTheDiffusionModels) {
  // A second init model whose diffusion models are zeroed: a decoder trained on encoded
  // latents cannot tell the two apart, one trained on sampled latents can.
  const std::string init = dir_->file("run/model.sage");
  io::ModelFile zeroed = io::load_model_file(init);
  size_t changed = 0;
  for (auto& [name, tensor] : zeroed.tensors)
    if (name.rfind("diffusion_", 0) == 0) {
      tensor = at::zeros_like(tensor);
      ++changed;
    }
  ASSERT_GT(changed, 10u);
  const std::string zeroed_init = dir_->file("zeroed_diffusion.sage");
  io::save_model_file(zeroed_init, zeroed);
  auto decoder_after = [&](const std::string& run, const std::string& from, int encoded_epochs) {
    RunOptions o = options(run);
    o.init_model = from;
    o.stages = {Stage::Decoder};
    o.overrides = {"decoder.epochs=1", "decoder.decoder_only_epochs=1",
                   "decoder.encoded_latent_epochs=" + std::to_string(encoded_epochs)};
    train_all(o);
    std::map<std::string, at::Tensor> decoder;
    for (const auto& [name, tensor] : io::load_model_file(o.run_dir + "/model.sage").tensors)
      if (name.rfind("decoder.", 0) == 0) decoder.emplace(name, tensor);
    return decoder;
  };
  auto same = [](const std::map<std::string, at::Tensor>& a, const std::map<std::string, at::Tensor>& b) {
    for (const auto& [name, tensor] : a)
      if (!at::equal(tensor, b.at(name))) return false;
    return true;
  };
  const auto encoded = decoder_after("encoded", init, 1);
  EXPECT_TRUE(same(encoded, decoder_after("encoded_zeroed", zeroed_init, 1)));
  const auto sampled = decoder_after("sampled", init, 0);
  EXPECT_FALSE(same(sampled, decoder_after("sampled_zeroed", zeroed_init, 0)));
  EXPECT_FALSE(same(encoded, sampled));

  RunOptions wrong = options("too_many_encoded");
  wrong.init_model = init;
  wrong.stages = {Stage::Decoder};
  wrong.overrides = {"decoder.epochs=2", "decoder.decoder_only_epochs=1", "decoder.encoded_latent_epochs=2"};
  try {
    train_all(wrong);
    FAIL() << "more encoded-latent epochs than decoder-only ones were accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("train.decoder.encoded_latent_epochs"), std::string::npos)
        << e.what();
  }
}

TEST_F(TrainRun, RefinerInputNoiseAndDropoutRoughenItsInputs) {
  const std::vector<Stage> before{Stage::VqvaeUpper, Stage::VqvaeLower, Stage::Decoder};
  RunOptions quiet = copy_run("refiner_plain", before);
  quiet.overrides = {"refiner.epochs=1"};
  RunOptions noisy = copy_run("refiner_noisy", before);
  noisy.overrides = {"refiner.epochs=1", "refiner.input_noise=0.05"};
  StageResult plain = train_stage(Stage::Refiner, quiet);
  StageResult noised = train_stage(Stage::Refiner, noisy);
  ASSERT_EQ(plain.step_losses.size(), noised.step_losses.size());
  ASSERT_FALSE(plain.step_losses.empty());
  // Same crops and start: only the noise differs, and it raises the first loss (the identity
  // refiner passes the noise through to the output).
  EXPECT_GT(noised.step_losses.front(), plain.step_losses.front());
  for (double l : noised.step_losses) EXPECT_TRUE(std::isfinite(l));
  // Inputs made with the decoder's dropout on are further from the motion than the pipeline's
  // own: the identity start passes their errors through.
  RunOptions dropped = copy_run("refiner_dropout", before);
  dropped.overrides = {"refiner.epochs=1", "refiner.input_dropout=true"};
  StageResult with_dropout = train_stage(Stage::Refiner, dropped);
  ASSERT_EQ(with_dropout.step_losses.size(), plain.step_losses.size());
  EXPECT_GT(with_dropout.step_losses.front(), plain.step_losses.front());
}

TEST_F(TrainRun, BentCopiesJoinTheTrainingSplitAsTheAugmentationMakesThem) {
  // Fixed bends (min == max), so each copy can be made again here from its file.
  AugmentConfig bent;
  bent.bent_copies = 2;
  bent.spine_degrees = {12, 12};
  bent.neck_degrees = {20, 20};
  bent.head_share = {0.5, 0.5};
  const MotionSet plain = load_motion_set(dir_->file("data"), "train", 8, 0, torch::kCPU);
  const MotionSet set = load_motion_set(dir_->file("data"), "train", 8, 0, torch::kCPU, bent);
  ASSERT_EQ(plain.size(), 4);
  ASSERT_EQ(set.size(), 12);
  EXPECT_EQ(set.bent_copies, 8);
  EXPECT_EQ(set.paths[4], plain.paths[0] + "#bent0");
  EXPECT_EQ(set.paths[5], plain.paths[0] + "#bent1");
  for (int64_t i = 0; i < plain.size(); ++i) {
    EXPECT_TRUE(at::equal(set.rows_of(set.rotations, i), plain.rows_of(plain.rotations, i)));
    const auto seq = data::read_sequence(dir_->file("data/" + plain.paths[size_t(i)]));
    const auto again = data::bend_spine(seq, data::SpineBend{12, 20, 0.5});
    const int64_t copy = 4 + 2 * i;
    EXPECT_TRUE(at::allclose(set.rows_of(set.rotations, copy), again.rotation_local, 1e-6, 1e-6));
    EXPECT_TRUE(
        at::allclose(set.rows_of(set.sparse, copy), data::sparse_to_joint_major(again.sparse), 1e-6, 1e-6));
    EXPECT_TRUE(at::equal(set.offsets[copy], plain.offsets[i]));
    // A bent copy differs from its recording in the spine and the sparse input, not the legs.
    auto recorded = plain.rows_of(plain.rotations, i).reshape({-1, 22, 6});
    auto bent_rows = set.rows_of(set.rotations, copy).reshape({-1, 22, 6});
    EXPECT_GT((bent_rows.select(1, 3) - recorded.select(1, 3)).abs().max().item<double>(), 1e-2);
    EXPECT_TRUE(at::allclose(bent_rows.select(1, 4), recorded.select(1, 4), 1e-6, 1e-6));  // a knee
    EXPECT_GT((set.rows_of(set.sparse, copy) - plain.rows_of(plain.sparse, i)).abs().max().item<double>(),
              1e-2);
  }
  // Random bends: the same set each time it is read, a different bend for each copy.
  bent.spine_degrees = {-5, 15};
  bent.neck_degrees = {0, 30};
  bent.head_share = {0, 1};
  const MotionSet a = load_motion_set(dir_->file("data"), "train", 8, 0, torch::kCPU, bent);
  const MotionSet b = load_motion_set(dir_->file("data"), "train", 8, 0, torch::kCPU, bent);
  EXPECT_TRUE(at::equal(a.sparse, b.sparse));
  EXPECT_FALSE(at::allclose(a.rows_of(a.sparse, 4), a.rows_of(a.sparse, 5)));

  // A crouch (here fixed) follows the bend: the copy is the bent sequence, crouched.
  bent.spine_degrees = {12, 12};
  bent.neck_degrees = {20, 20};
  bent.head_share = {0.5, 0.5};
  bent.crouch_metres = {0.04, 0.04};
  const MotionSet low = load_motion_set(dir_->file("data"), "train", 8, 0, torch::kCPU, bent);
  ASSERT_EQ(low.size(), 12);
  const auto first = data::read_sequence(dir_->file("data/" + plain.paths[0]));
  const auto crouched = data::crouch(data::bend_spine(first, data::SpineBend{12, 20, 0.5}), 0.04);
  EXPECT_TRUE(at::allclose(low.rows_of(low.rotations, 4), crouched.rotation_local, 1e-6, 1e-6));
  EXPECT_TRUE(
      at::allclose(low.rows_of(low.sparse, 4), data::sparse_to_joint_major(crouched.sparse), 1e-6, 1e-6));
  EXPECT_GT((low.rows_of(low.rotations, 4) - set.rows_of(set.rotations, 4)).abs().max().item<double>(), 1e-2);

  // A run with bent and mirrored copies trains on them and says so in its model file, counting
  // the recorded sequences apart from every kind of copy.
  RunOptions o = options("bent_copies");
  o.init_model = dir_->file("run/model.sage");
  o.stages = {Stage::Decoder};
  o.overrides = {"decoder.epochs=1", "decoder.decoder_only_epochs=1", "decoder.encoded_latent_epochs=1",
                 "augment.bent_copies=1", "augment.mirror=true"};
  const auto results = train_all(o);
  ASSERT_EQ(results.size(), 1u);
  EXPECT_EQ(results[0].step_losses.size(), 12u);  // three times the sequences: three times the windows
  const auto meta = nlohmann::json::parse(io::load_model_file(o.run_dir + "/model.sage").meta_json);
  EXPECT_EQ(meta["training_data"]["sequences"], 4);
  EXPECT_EQ(meta["training_data"]["bent_copies"], 4);
  EXPECT_EQ(meta["training_data"]["mirrored_copies"], 4);
  EXPECT_EQ(meta["training_data"]["reversed_copies"], 0);
  EXPECT_EQ(meta["training_data"]["speed_copies"], 0);
}

TEST(TrainConfig, ReleasedPresetHoldsTheDefaults) {
  auto doc = engine::load_preset_document(std::string(SAGE_SOURCE_DIR) + "/configs/sage.json");
  ASSERT_TRUE(doc.contains("train"));
  TrainConfig released = train_config_from_json(doc["train"], "sage.json");
  EXPECT_EQ(train_config_to_json(released), train_config_to_json(TrainConfig()));
  EXPECT_EQ(released.vqvae.optimizer.betas, (std::vector<double>{0.9, 0.99}));
  EXPECT_EQ(released.diffusion_lower.optimizer.milestones, (std::vector<int64_t>{15, 20}));
  EXPECT_DOUBLE_EQ(released.refiner.optimizer.lr_at(14), 8e-5);
  EXPECT_DOUBLE_EQ(released.refiner.optimizer.lr_at(15), 8e-5 * 0.2);
  EXPECT_DOUBLE_EQ(released.vqvae.optimizer.lr_at(50), 1e-4 * 0.25 * 0.25);
  auto small = engine::load_preset_document(std::string(SAGE_SOURCE_DIR) + "/configs/sage-small.json");
  ASSERT_TRUE(small.contains("train"));
  EXPECT_NO_THROW(train_config_from_json(small["train"], "sage-small.json"));
  // sage-small-fast trains as sage-small does.
  auto fast = engine::load_preset_document(std::string(SAGE_SOURCE_DIR) + "/configs/sage-small-fast.json");
  EXPECT_EQ(fast["train"], small["train"]);
}

TEST(TrainConfig, OverridesChangeOneKeyAndRejectMistakes) {
  nlohmann::json base = train_config_to_json(TrainConfig());
  TrainConfig c = train_config_from_json(
      apply_overrides(base, {"vqvae.lr=2e-4", "decoder.epochs=3", "refiner.milestones=[4,8]",
                             "refiner.input_dropout=true"}),
      "--set");
  EXPECT_TRUE(c.refiner.input_dropout);
  EXPECT_DOUBLE_EQ(c.vqvae.optimizer.lr, 2e-4);
  EXPECT_EQ(c.decoder.epochs, 3);
  EXPECT_EQ(c.refiner.optimizer.milestones, (std::vector<int64_t>{4, 8}));
  EXPECT_DOUBLE_EQ(c.diffusion_upper.optimizer.lr, 2e-4);  // untouched default
  auto fails_with = [&](const std::string& set, const std::string& needle) {
    try {
      train_config_from_json(apply_overrides(base, {set}), "--set");
      ADD_FAILURE() << set << " was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  fails_with("vqvae.lrr=1", "no training setting 'vqvae.lrr'");
  fails_with("decoder.epochs=2.5", "expected an integer");
  fails_with("vqvae.lr=fast", "expected a number");
  fails_with("vqvae.lr", "expected KEY=VALUE");
  fails_with("vqvae.batch_size=0", "train.vqvae.batch_size");
  fails_with("precision=fp16", "train.precision: expected \"bf16\" or \"fp32\", got \"fp16\"");
  fails_with("precision=16", "expected a string");
  fails_with("refiner.input_noise=-0.1", "train.refiner.input_noise: expected >= 0");
  fails_with("refiner.input_dropout=1", "expected a boolean, got an integer");
  fails_with("decoder.hand_weight=-1", "train.decoder.hand_weight: expected >= 0");
  fails_with("augment.bent_copies=-1", "train.augment.bent_copies: expected >= 0");
  fails_with("augment.neck_degrees=[30,10]", "train.augment.neck_degrees: expected [min, max]");
  fails_with("augment.spine_degrees=[0]", "train.augment.spine_degrees: expected [min, max]");
  fails_with("augment.head_share=[0,2]", "train.augment.head_share: expected [min, max] within [0, 1]");
  fails_with("augment.crouch_metres=[0,0.8]",
             "train.augment.crouch_metres: expected [min, max] within [0, 0.5] metres");
  EXPECT_EQ(
      train_config_from_json(apply_overrides(base, {"augment.bent_copies=2"}), "--set").augment.bent_copies,
      2);
  EXPECT_EQ(TrainConfig().augment.bent_copies, 0);  // the released recipe has none
  // The crouch range goes into a run's config.json and comes back from it.
  const TrainConfig crouched =
      train_config_from_json(apply_overrides(base, {"augment.crouch_metres=[0,0.03]"}), "--set");
  EXPECT_EQ(crouched.augment.crouch_metres, (std::vector<double>{0, 0.03}));
  const auto written = nlohmann::json::parse(train_config_to_json(crouched).dump());
  EXPECT_EQ(written["augment"]["crouch_metres"], nlohmann::json::parse("[0, 0.03]"));
  EXPECT_EQ(train_config_from_json(written, "config.json").augment.crouch_metres,
            crouched.augment.crouch_metres);
  EXPECT_EQ(TrainConfig().augment.crouch_metres, (std::vector<double>{0, 0}));  // none by default
  EXPECT_EQ(train_config_from_json(apply_overrides(base, {"precision=fp32"}), "--set").precision, "fp32");
  EXPECT_EQ(TrainConfig().precision, "bf16");
  try {
    train_config_from_json(nlohmann::json{{"vqvae", {{"epoch", 3}}}}, "preset.json");
    ADD_FAILURE() << "unknown key accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("preset.json: train.vqvae.epoch: unknown key"), std::string::npos)
        << e.what();
  }
}

TEST(TrainConfig, MotionCopySettingsRoundTripAndBadOnesAreRefused) {
  const nlohmann::json base = train_config_to_json(TrainConfig());
  // None by default: the released recipe is unchanged.
  const AugmentConfig none;
  EXPECT_FALSE(none.mirror);
  EXPECT_FALSE(none.reverse_locomotion);
  EXPECT_EQ(none.reverse_pattern, "walk|run");
  EXPECT_EQ(none.speed_copies, 0);
  EXPECT_EQ(none.speed_range, (std::vector<double>{0.8, 1.25}));
  const TrainConfig set = train_config_from_json(
      apply_overrides(base, {"augment.mirror=true", "augment.reverse_locomotion=true",
                             "augment.reverse_pattern=jog|stroll", "augment.speed_copies=3",
                             "augment.speed_range=[0.6,1.7]"}),
      "--set");
  EXPECT_TRUE(set.augment.mirror);
  EXPECT_TRUE(set.augment.reverse_locomotion);
  EXPECT_EQ(set.augment.reverse_pattern, "jog|stroll");
  EXPECT_EQ(set.augment.speed_copies, 3);
  EXPECT_EQ(set.augment.speed_range, (std::vector<double>{0.6, 1.7}));
  // Through a run's config.json and back.
  const auto written = nlohmann::json::parse(train_config_to_json(set).dump());
  EXPECT_EQ(written["augment"]["mirror"], true);
  EXPECT_EQ(written["augment"]["reverse_locomotion"], true);
  EXPECT_EQ(written["augment"]["reverse_pattern"], "jog|stroll");
  EXPECT_EQ(written["augment"]["speed_copies"], 3);
  EXPECT_EQ(written["augment"]["speed_range"], nlohmann::json::parse("[0.6, 1.7]"));
  EXPECT_EQ(train_config_to_json(train_config_from_json(written, "config.json")), train_config_to_json(set));
  auto fails_with = [&](const std::string& assignment, const std::string& needle) {
    try {
      train_config_from_json(apply_overrides(base, {assignment}), "--set");
      ADD_FAILURE() << assignment << " was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  fails_with("augment.mirror=1", "expected a boolean, got an integer");
  fails_with("augment.reverse_pattern=walk(", "train.augment.reverse_pattern: not a regular expression");
  fails_with("augment.speed_copies=-1", "train.augment.speed_copies: expected >= 0");
  fails_with("augment.speed_pattern=walk(", "train.augment.speed_pattern: not a regular expression");
  fails_with("augment.speed_copies=1.5", "expected an integer");
  for (const char* range : {"[0.4,1]", "[1,2.5]", "[1.2,0.9]", "[1]"})
    fails_with(std::string("augment.speed_range=") + range,
               "train.augment.speed_range: expected [min, max] factors within [0.5, 2]");
  try {
    train_config_from_json(nlohmann::json{{"augment", {{"mirror", "yes"}}}}, "preset.json");
    ADD_FAILURE() << "a string mirror accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("preset.json: train.augment.mirror: expected true or false"),
              std::string::npos)
        << e.what();
  }
}

TEST(MotionCopies, FollowTheRecordedSequencesAsTheAugmentationsMakeThem) {
  TempDir dir;
  test::write_training_data(dir.file("data"));  // seq_0 .. seq_3 for training, 48 frames each
  const std::string data = dir.file("data");
  const MotionSet plain = load_motion_set(data, "train", 8, 0, torch::kCPU);
  ASSERT_EQ(plain.size(), 4);
  EXPECT_EQ(plain.copies(), 0);
  AugmentConfig augment;
  augment.mirror = true;
  augment.reverse_locomotion = true;
  augment.reverse_pattern = "SEQ_[13]";  // case-insensitive
  augment.speed_copies = 2;
  augment.speed_range = {1.5, 1.5};  // fixed, so each copy can be made again here
  augment.bent_copies = 1;
  augment.spine_degrees = {12, 12};
  augment.neck_degrees = {20, 20};
  augment.head_share = {0.5, 0.5};
  const MotionSet set = load_motion_set(data, "train", 8, 0, torch::kCPU, augment, 7);
  // Each speed copy comes with its mirror image (mirror is on).
  ASSERT_EQ(set.size(), 4 + 4 + 2 + 16 + 4);
  EXPECT_EQ(set.mirrored_copies, 4);
  EXPECT_EQ(set.reversed_copies, 2);
  EXPECT_EQ(set.speed_copies, 16);
  EXPECT_EQ(set.bent_copies, 4);
  EXPECT_EQ(set.copies(), 26);
  EXPECT_EQ(set.paths[4], "seq_0.npz#mirrored");
  EXPECT_EQ(set.paths[8], "seq_1.npz#reversed");
  EXPECT_EQ(set.paths[9], "seq_3.npz#reversed");
  EXPECT_EQ(set.paths[10], "seq_0.npz#speed0");
  EXPECT_EQ(set.paths[11], "seq_0.npz#speed0#mirrored");
  EXPECT_EQ(set.paths[12], "seq_0.npz#speed1");
  EXPECT_EQ(set.paths[26], "seq_0.npz#bent0");
  auto same_as = [&](int64_t copy, const data::PreparedSequence& expected) {
    ASSERT_EQ(set.frames[size_t(copy)], expected.num_frames()) << set.paths[size_t(copy)];
    EXPECT_TRUE(at::allclose(set.rows_of(set.rotations, copy), expected.rotation_local, 1e-6, 1e-6))
        << set.paths[size_t(copy)];
    EXPECT_TRUE(
        at::allclose(set.rows_of(set.sparse, copy), data::sparse_to_joint_major(expected.sparse), 1e-6, 1e-6))
        << set.paths[size_t(copy)];
    EXPECT_TRUE(at::allclose(set.offsets[copy], expected.skeleton.offsets.to(torch::kFloat), 1e-6, 1e-6))
        << set.paths[size_t(copy)];
  };
  std::vector<data::PreparedSequence> recorded;
  for (int i = 0; i < 4; ++i)
    recorded.push_back(data::read_sequence(data + "/seq_" + std::to_string(i) + ".npz"));
  for (int i = 0; i < 4; ++i) {
    EXPECT_TRUE(at::equal(set.rows_of(set.rotations, i), plain.rows_of(plain.rotations, i)));
    same_as(4 + i, data::mirror(recorded[size_t(i)]));
    same_as(10 + 4 * i, data::change_speed(recorded[size_t(i)], 1.5));
    same_as(11 + 4 * i, data::mirror(data::change_speed(recorded[size_t(i)], 1.5)));
    same_as(26 + i, data::bend_spine(recorded[size_t(i)], data::SpineBend{12, 20, 0.5}));
  }
  same_as(8, data::reverse_time(recorded[1]));
  same_as(9, data::reverse_time(recorded[3]));
  EXPECT_EQ(set.frames[10], 32);  // floor(47 / 1.5) + 1
  // Copies are new motion, not the recorded one again.
  for (int64_t copy : {4, 8, 10})
    EXPECT_FALSE(at::allclose(set.rows_of(set.sparse, copy).narrow(0, 0, 8),
                              set.rows_of(set.sparse, copy == 8 ? 1 : 0).narrow(0, 0, 8), 1e-3, 1e-3))
        << set.paths[size_t(copy)];

  // Drawn speeds: the same set each time it is read, a different speed for each copy, within
  // the range's frame counts.
  augment.speed_range = {0.8, 1.25};
  const MotionSet a = load_motion_set(data, "train", 8, 0, torch::kCPU, augment, 7);
  const MotionSet b = load_motion_set(data, "train", 8, 0, torch::kCPU, augment, 7);
  EXPECT_EQ(a.frames, b.frames);
  EXPECT_TRUE(at::equal(a.sparse, b.sparse));
  std::set<int64_t> lengths;
  for (int64_t k = 10; k < 26; ++k) {
    EXPECT_GE(a.frames[size_t(k)], int64_t(47 / 1.25) + 1) << a.paths[size_t(k)];
    EXPECT_LE(a.frames[size_t(k)], int64_t(47 / 0.8) + 1) << a.paths[size_t(k)];
    lengths.insert(a.frames[size_t(k)]);
  }
  EXPECT_GT(lengths.size(), 2u);
  // speed_pattern: speed copies of the matching sequences alone.
  augment.speed_pattern = "seq_2";
  const MotionSet only = load_motion_set(data, "train", 8, 0, torch::kCPU, augment, 7);
  EXPECT_EQ(only.speed_copies, 4);
  EXPECT_EQ(only.paths[10], "seq_2.npz#speed0");
  augment.speed_pattern.clear();
  // A speed copy shorter than a window is left out, and counted.
  augment.speed_range = {2, 2};
  const MotionSet windows_of_30 = load_motion_set(data, "train", 30, 0, torch::kCPU, augment, 7);
  EXPECT_EQ(windows_of_30.speed_copies, 0);
  EXPECT_EQ(windows_of_30.skipped_short, 16);  // each copy and its mirror image
  EXPECT_EQ(windows_of_30.size(), 4 + 4 + 2 + 4);
}

}  // namespace
}  // namespace sage::train
