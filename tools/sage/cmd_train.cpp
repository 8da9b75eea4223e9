// sage train: every SAGE training stage from prepared sequences into one run folder.
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <memory>

#include "command.h"
#include "core/progress.h"
#include "dist/group.h"
#include "model/torch_runtime.h"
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
  std::vector<std::string> fresh;
  int nproc = 0;
  double dist_timeout = 1800;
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
  cmd->add_option("--stop-after-steps", a.run.stop_after_steps,
                  "Stop after N optimizer steps of this call with a checkpoint, as Ctrl-C does "
                  "(for time-limited jobs; continue with --resume)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--nproc", a.nproc,
                  "Train data-parallel as N local ranks: starts N copies of this command with the "
                  "torchrun variables set (launchers such as torchrun or srun set them instead)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--dist-timeout", a.dist_timeout,
                  "Seconds a rank of a data-parallel run waits for the others before it stops, "
                  "naming the rank that does not answer")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
}

// This command's arguments without --nproc, for the ranks it starts.
std::vector<std::string> rank_command() {
  std::vector<std::string> args;
  std::ifstream in("/proc/self/cmdline", std::ios::binary);  // its size reads as 0: read to the end
  const std::string cmdline{std::istreambuf_iterator<char>(in), {}};
  for (size_t at = 0; at < cmdline.size();) {
    const size_t end = cmdline.find('\0', at);
    args.push_back(cmdline.substr(at, end - at));
    at = end == std::string::npos ? cmdline.size() : end + 1;
  }
  std::vector<std::string> out;
  char exe[4096];
  const ssize_t n = ::readlink("/proc/self/exe", exe, sizeof exe - 1);
  out.push_back(n > 0 ? std::string(exe, size_t(n)) : args.front());
  for (size_t i = 1; i < args.size(); ++i) {
    if (args[i] == "--nproc") {
      ++i;
      continue;
    }
    if (args[i].rfind("--nproc=", 0) == 0) continue;
    out.push_back(args[i]);
  }
  return out;
}

// Joins the data-parallel run the environment describes, if any. False when this process
// started the ranks itself (--nproc) and they are done.
bool join_world(TrainArgs& a) {
  if (a.nproc > 0) {
    if (std::getenv("WORLD_SIZE"))
      sage::fail("--nproc", "WORLD_SIZE is set: a launcher started this rank already; leave out --nproc");
    const int code = sage::dist::run_local_ranks(a.nproc, rank_command(), a.dist_timeout + 10);
    if (code != 0) throw CLI::RuntimeError(code);
    return false;
  }
  const auto world = sage::dist::world_from_environment();
  if (!world || world->size == 1) return true;
  if (sage::cli::global_options().threads == 0) sage::configure_threads(sage::dist::threads_per_rank(*world));
  if (a.run.device == "cuda") a.run.device = "cuda:" + std::to_string(world->local_rank);  // one GPU a rank
  a.run.group = std::make_shared<sage::dist::Group>(
      *world, a.run.device, std::chrono::milliseconds(int64_t(a.dist_timeout * 1000.0)));
  if (world->rank > 0) a.run.quiet = true;  // rank 0 reports
  return true;
}

// False when the ranks this process started did the training (--nproc).
bool finish_options(TrainArgs& a) {
  a.run.quiet = sage::cli::global_options().quiet;
  if (a.val_sequences >= 0)
    a.run.overrides.push_back("validation.sequences=" + std::to_string(a.val_sequences));
  if (a.seed >= 0) a.run.seed = uint64_t(a.seed);
  a.run.stages.clear();
  for (const auto& name : a.stages) a.run.stages.push_back(sage::train::parse_stage(name, "--stages"));
  a.run.fresh.clear();
  for (const auto& name : a.fresh) a.run.fresh.push_back(sage::train::parse_stage(name, "--fresh"));
  if (!join_world(a)) return false;
  sage::keep_freed_memory();
  std::signal(SIGINT, on_interrupt);
  return true;
}

void report(const std::vector<sage::train::StageResult>& results, const RunOptions& run) {
  const bool reports = !run.group || run.group->leads();
  for (const auto& r : results) {
    if (!reports) break;
    std::printf("%-16s %s  %s\n", sage::train::stage_name(r.stage).c_str(),
                r.already_done ? "already trained" : sage::format_duration(r.wall_seconds).c_str(),
                r.last_epoch.is_null() ? "" : r.last_epoch.dump().c_str());
  }
  if (!results.empty() && results.back().interrupted) {
    if (reports) std::printf("interrupted: checkpoint saved; continue with the same command and --resume\n");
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
      if (!finish_options(*args)) return;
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
      if (!finish_options(*args)) return;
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
  all->add_option("--fresh", args->fresh,
                  "With --init: these stages' networks start from a fresh initialisation, not the "
                  "model's (retrain part of a model from scratch, e.g. --stages "
                  "vqvae-lower,diffusion-lower,decoder --fresh vqvae-lower,diffusion-lower)")
      ->delimiter(',');
  all->callback([args] {
    if (!finish_options(*args)) return;
    auto results = sage::train::train_all(args->run);
    report(results, args->run);
    if (!args->run.group || args->run.group->leads())
      std::printf("model %s/model.sage\n", args->run.run_dir.c_str());
  });
});

}  // namespace
