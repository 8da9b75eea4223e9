// sage train: every SAGE training stage from prepared sequences into one run folder.
#include <csignal>
#include <cstdio>
#include <memory>

#include "command.h"
#include "core/progress.h"
#include "model/runtime.h"
#include "sage/error.h"
#include "train/trainer.h"

namespace {

using sage::train::RunOptions;
using sage::train::Stage;

// The first Ctrl-C asks the loop to save a checkpoint and stop; a second one kills as usual.
void on_interrupt(int) {
  sage::train::interrupt_flag().store(true);
  std::signal(SIGINT, SIG_DFL);
}

struct TrainArgs {
  RunOptions run;
  std::string part = "upper";
  int64_t val_sequences = -1;
  int64_t seed = -1;
  std::vector<std::string> stages;
};

void add_common(CLI::App* cmd, TrainArgs& a) {
  cmd->add_option("--run", a.run.run_dir, "Run folder (each stage in RUN/<stage>/)")->required();
  cmd->add_option("--data", a.run.data_dir,
                  "Prepared sequences (DIR/manifest.json): train split to train, validation split "
                  "to validate")
      ->required();
  cmd->add_option("--config", a.run.config,
                  "Preset name or file (default: the run's config.json, else sage)");
  cmd->add_option("--set", a.run.overrides,
                  "Override a training setting of the preset's \"train\" object, e.g. "
                  "--set vqvae.lr=2e-4 --set decoder.epochs=3")
      ->take_all()
      ->expected(1);
  cmd->add_option("--seed", a.seed, "Random seed (overrides train.seed)")->check(CLI::NonNegativeNumber);
  cmd->add_option("--device", a.run.device, "cpu or cuda[:N]")->capture_default_str();
  cmd->add_flag("--resume", a.run.resume, "Continue from the stage's checkpoint");
  cmd->add_option("--init", a.run.init_model,
                  "Start every network from this model's weights (a .sage of the run's preset) "
                  "instead of a fresh initialisation: fine-tuning; stages the run has not trained "
                  "keep its weights; a network this call trains whose sizes the run's --config "
                  "changed starts fresh: wholly for another width (e.g. a wider decoder), from "
                  "the blocks both have for another depth (e.g. 3 DiT blocks, not 4)")
      ->check(CLI::ExistingFile);
  cmd->add_option("--val-sequences", a.val_sequences,
                  "Validation sequences for the per-epoch metrics (0: all; same as --set "
                  "validation.sequences=N)")
      ->check(CLI::NonNegativeNumber);
}

void finish_options(TrainArgs& a) {
  a.run.quiet = sage::cli::global_options().quiet;
  if (a.val_sequences >= 0)
    a.run.overrides.push_back("validation.sequences=" + std::to_string(a.val_sequences));
  if (a.seed >= 0) a.run.seed = uint64_t(a.seed);
  a.run.stages.clear();
  for (const auto& name : a.stages) a.run.stages.push_back(sage::train::parse_stage(name, "--stages"));
  sage::keep_freed_memory();
  std::signal(SIGINT, on_interrupt);
}

void report(const std::vector<sage::train::StageResult>& results, const RunOptions& run) {
  for (const auto& r : results) {
    std::printf("%-16s %s  %s\n", sage::train::stage_name(r.stage).c_str(),
                r.already_done ? "already trained" : sage::format_duration(r.wall_seconds).c_str(),
                r.last_epoch.is_null() ? "" : r.last_epoch.dump().c_str());
  }
  if (!results.empty() && results.back().interrupted) {
    std::printf("interrupted: checkpoint saved; continue with the same command and --resume\n");
    throw CLI::RuntimeError(130);
  }
}

sage::cli::CommandRegistrar register_train(40, [](CLI::App& app) {
  auto* train = app.add_subcommand(
      "train", "Train SAGE stages from prepared sequences (vqvae, diffusion, decoder, refiner, all)");
  train->require_subcommand(1);
  auto args = std::make_shared<TrainArgs>();

  auto add_part_stage = [&](const char* name, const char* help, Stage upper, Stage lower) {
    auto* cmd = train->add_subcommand(name, help);
    add_common(cmd, *args);
    cmd->add_option("--part", args->part, "Body part")
        ->check(CLI::IsMember({"upper", "lower"}))
        ->capture_default_str();
    cmd->callback([args, upper, lower] {
      finish_options(*args);
      Stage stage = args->part == "upper" ? upper : lower;
      args->run.stages = {stage};
      report({sage::train::train_stage(stage, args->run)}, args->run);
    });
  };
  add_part_stage("vqvae", "Train a part VQ-VAE (SAGE.md section 3)", Stage::VqvaeUpper, Stage::VqvaeLower);
  add_part_stage("diffusion", "Train a part latent diffusion model (section 4)", Stage::DiffusionUpper,
                 Stage::DiffusionLower);

  auto add_stage = [&](const char* name, const char* help, Stage stage) {
    auto* cmd = train->add_subcommand(name, help);
    add_common(cmd, *args);
    cmd->callback([args, stage] {
      finish_options(*args);
      args->run.stages = {stage};
      report({sage::train::train_stage(stage, args->run)}, args->run);
    });
  };
  add_stage("decoder",
            "Train the full-body decoder, then fine-tune it with both diffusion models "
            "(section 5)",
            Stage::Decoder);
  add_stage("refiner", "Train the refiner on the frozen pipeline's outputs (section 6)", Stage::Refiner);

  auto* all = train->add_subcommand("all", "Train every stage in order, then write RUN/model.sage");
  add_common(all, *args);
  all->add_option("--data-note", args->run.data_note,
                  "Provenance and licence of the training data, stored in model.sage");
  sage::cli::add_precision_option(all, args->run.half_precision, "--full-precision");
  all->add_option("--stages", args->stages,
                  "Train only these stages (e.g. decoder,refiner); the others keep the run's or "
                  "--init's weights")
      ->delimiter(',');
  all->callback([args] {
    finish_options(*args);
    auto results = sage::train::train_all(args->run);
    report(results, args->run);
    std::printf("model %s/model.sage\n", args->run.run_dir.c_str());
  });
});

}  // namespace
