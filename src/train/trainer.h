#pragma once
// `sage train`: every SAGE stage (SAGE.md sections 3-6) from prepared sequences into one run
// folder:
//   RUN/config.json          the preset document the run trains (model + merged "train")
//   RUN/<stage>/checkpoint.pt  written every epoch (and on Ctrl-C), atomically
//   RUN/<stage>/weights.sage   the stage's modules when it is done; later stages load these
//   RUN/<stage>/log.csv, log.jsonl, curves.png   per-epoch training and validation losses/metrics
//   RUN/model.sage           after `train all`: the whole model, config and provenance
//   RUN/metrics.json         after `train all`: the validation metrics of the model, without its
//                            refiner, of the mean pose, and of the true motion's latents through
//                            the decoder and through the VQ-VAEs (each stage's share of the error)
// A run may start from a trained model (`init_model`): fine-tuning some stages of it, the others
// kept as they are.
// Stages: vqvae-upper, vqvae-lower, diffusion-upper, diffusion-lower, decoder, refiner.
#include <atomic>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace sage::dist {
class Group;
}

namespace sage::train {

enum class Stage { VqvaeUpper, VqvaeLower, DiffusionUpper, DiffusionLower, Decoder, Refiner };

const std::vector<Stage>& all_stages();                                // in training order
std::string stage_name(Stage stage);                                   // "vqvae-upper", ...
std::string stage_command(Stage stage);                                // "sage train vqvae --part upper", ...
Stage parse_stage(const std::string& name, const std::string& where);  // inverse of stage_name

struct RunOptions {
  std::string run_dir;
  std::string data_dir;
  std::string config;                  // preset name or file; empty: the run's, else "sage"
  std::vector<std::string> overrides;  // "stage.key=value" over the preset's "train"
  std::optional<uint64_t> seed;        // overrides train.seed
  std::string device = "cpu";
  bool resume = false;  // continue a stage from its checkpoint
  bool quiet = false;
  bool half_precision = true;  // model.sage storage (train all)
  std::string data_note;       // provenance/licence of the training data, for model.sage
  // A model file (.sage) of the run's architecture: every network starts from its weights instead
  // of a fresh initialisation, and a stage the run has not trained takes its weights from it.
  // Kept in RUN/config.json, so a resumed run needs it only once.
  std::string init_model;
  // The stages this call trains (empty: every one). A stage left out keeps the weights the run
  // already has for it, else init_model's. The network a stage trains whose sizes differ from
  // init_model's (the run's config changed them) starts fresh instead: wholly where a width
  // changed (e.g. a wider decoder); where only the depth did (e.g. 3 DiT blocks, not 4), from the
  // tensors both have (its first blocks and every other layer), the rest fresh.
  std::vector<Stage> stages;
  // With init_model: these stages' networks start from a fresh initialisation all the same
  // (retraining part of a model from scratch, e.g. the lower body). Each must be a stage this call
  // trains. Kept in RUN/config.json like init_model.
  std::vector<Stage> fresh;
  // Behave as if interrupted once this many optimizer steps ran in this call.
  int64_t stop_after_steps = -1;
  // Data-parallel training (null: this process alone). Every rank runs the same call: each
  // trains on its shard of every global batch, the gradients and loss terms summed over the
  // ranks; every rank validates its share of the validation data (the figures reduced over the
  // ranks), rank 0 alone writes checkpoints, logs, curves and weights.
  std::shared_ptr<dist::Group> group;
};

struct StageResult {
  Stage stage = Stage::VqvaeUpper;
  bool interrupted = false;         // stopped early; the checkpoint holds where
  bool already_done = false;        // --resume found the stage finished
  int64_t epochs_run = 0;           // in this call
  std::vector<double> step_losses;  // total loss of every optimizer step in this call
  double wall_seconds = 0;
  nlohmann::json last_epoch;  // the last log record (losses, validation, metrics)
};

// Set from a SIGINT handler: the loop finishes its step, saves a checkpoint and returns.
std::atomic<bool>& interrupt_flag();

StageResult train_stage(Stage stage, const RunOptions& options);
// Every stage in order, then RUN/model.sage (stops early, without it, when interrupted).
std::vector<StageResult> train_all(const RunOptions& options);

// Benchmarks (bench_training): `warmup` untimed then `steps` timed optimizer steps of one stage
// at its preset batch, from the run's weights of the earlier stages, at `epoch`'s phase and
// learning rate, with the loop's sampler and seed, without validation or checkpoints.
struct StepTimes {
  std::vector<double> seconds;  // wall seconds of each timed step (loss read back included)
  std::vector<double> losses;   // its total loss
  std::string precision;        // the run's precision note
  double reduce_seconds = 0;    // of the timed steps, in the all-reduce (options.group)
};
StepTimes time_training_steps(Stage stage, const RunOptions& options, int64_t epoch, int64_t warmup,
                              int64_t steps);

}  // namespace sage::train
