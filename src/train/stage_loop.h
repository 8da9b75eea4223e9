#pragma once
// Internals of `sage train` shared by the loop (trainer.cpp) and the stage definitions
// (stages.cpp): the run being trained and the description of one stage.
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <functional>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "data/sequence.h"
#include "engine/config.h"
#include "model/sage_model.h"
#include "train/checkpoint.h"
#include "train/dataset.h"
#include "train/losses.h"
#include "train/train_config.h"
#include "train/trainer.h"

namespace sage::train::detail {

using Values = std::vector<std::pair<std::string, double>>;

// One run folder: its configuration, the model, the data (loaded on first use).
class RunContext {
 public:
  explicit RunContext(const RunOptions& options);

  const RunOptions& options() const { return options_; }
  const nlohmann::json& document() const { return document_; }
  const engine::ModelConfig& model_config() const { return model_config_; }
  const TrainConfig& config() const { return config_; }
  const torch::Device& device() const { return device_; }
  model::SageModel& model() { return model_; }
  const MotionSet& train_set();
  const MotionSet& validation_set();
  // The validation sequences for metrics and whole-sequence losses (validation.sequences).
  const MotionSet& metric_set();
  // The same sequences as prepared (ground truth for the metrics).
  const std::vector<data::PreparedSequence>& metric_sequences();
  // Fixed validation windows of the model's length (drawn once from validation.seed).
  const std::vector<Crop>& validation_windows();
  std::string stage_dir(Stage stage) const;
  // Loads RUN/<stage>/weights.sage into the model. A stage the run has not trained keeps the
  // weights of the run's init model; without one it fails naming the stage to train first.
  void load_stage_weights(Stage stage);
  bool stage_finished(Stage stage) const;
  ObservedJoints observed() const;
  // Whether the trained networks' forward passes run in bf16 (train.precision "bf16" on a CPU
  // with AVX512-BF16), and the sentence saying which precision this run trains in and why.
  bool bf16() const { return bf16_; }
  const std::string& precision_note() const { return precision_note_; }
  // The model file every network started from (absolute path), or empty.
  const std::string& init_model() const { return init_model_; }
  // Whether this process writes the run's files: rank 0 of a data-parallel run, or the only one.
  bool writes_files() const;

 private:
  RunOptions options_;
  nlohmann::json document_;
  engine::ModelConfig model_config_;
  TrainConfig config_;
  torch::Device device_;
  bool bf16_ = false;
  std::string precision_note_;
  std::string init_model_;
  model::SageModel model_{nullptr};
  std::optional<MotionSet> train_, validation_, metric_;
  std::optional<std::vector<data::PreparedSequence>> metric_sequences_;
  std::vector<Crop> validation_windows_;
};

// One optimizer step's crops: plan rows [begin, begin + count) are the global batch; this process
// computes its rows [begin + offset, begin + offset + local) (all of them alone). Random draws
// over the batch and the VQ-VAE's batch statistics take the whole batch (model/batch_shard.h).
struct StepBatch {
  int64_t begin = 0, count = 0, offset = 0, local = 0;
  int64_t first() const { return begin + offset; }
};

// A stage as the generic loop sees it.
struct StageSpec {
  Stage stage = Stage::VqvaeUpper;
  int64_t epochs = 0;
  int64_t batch_size = 1;
  NamedModules saved;  // checkpointed every epoch, written to weights.sage at the end
  // Optimizer phases (the decoder switches to joint fine-tuning with a fresh AdamW).
  std::function<int(int64_t epoch)> phase = [](int64_t) { return 0; };
  std::function<std::unique_ptr<torch::optim::AdamW>(int phase)> make_optimizer;
  std::function<double(int64_t epoch)> learning_rate;
  std::function<void(int64_t epoch)> set_modes;
  // The epoch's crops, drawn from the loop's sampler.
  std::function<std::vector<Crop>(std::mt19937_64& sampler)> plan;
  // Loss terms ("total" first) of this process's crops of `batch`, each the mean over them.
  std::function<LossTerms(const std::vector<Crop>& plan, const StepBatch& batch, int64_t epoch)> step;
  // Validation losses and metrics after an epoch (the model is left in any mode). Every rank of a
  // data-parallel run calls it: each takes its share of the windows and sequences, and every rank
  // returns the figures of all of them (those one process gives, to rounding).
  std::function<Values(int64_t epoch)> validate;
  // Where set, the stage ships its best weights instead of its last: the loop validates the
  // starting weights too (as epoch 0), scores every epoch's record against that start (lower
  // is better; the largest double: not acceptable), keeps the best weights in RUN/<stage>/best.sage and
  // writes them as the stage's weights.
  std::function<double(const nlohmann::json& record, const nlohmann::json& start)> score;
};

// This process's place among the ranks: {rank, ranks} ({0, 1} alone).
std::pair<int, int> rank_of(const RunContext& run);
// Rank `rank`'s part {offset, count} of `count` items (the first ranks take one more where it
// does not divide).
std::pair<int64_t, int64_t> shard_of(int64_t count, int rank, int ranks);
// `sums` (named sums over this process's share of something, each rank's in the same order or
// empty where it had no share) summed over the ranks: rank 0's names, in its order. Alone: as they are.
Values sum_over_ranks(RunContext& run, const Values& sums, const std::string& where);

StageSpec make_stage(RunContext& run, Stage stage);

// Metrics on the validation metric sequences of the finished model, of the model without its
// refiner, of the mean training pose placed at the tracked head (the same evaluation), and, to
// show each stage's share of the error, of the VQ-VAEs' latents of the true motion decoded by
// the full-body decoder (exact diffusion models) and by the VQ-VAEs' own decoders. One process
// (rank 0) computes them all.
nlohmann::json reference_metrics(RunContext& run);

// AdamW over `params` with the settings of `optimizer`.
std::unique_ptr<torch::optim::AdamW> make_adamw(const std::vector<torch::Tensor>& params,
                                                const OptimizerConfig& optimizer, double lr);

}  // namespace sage::train::detail
