// sage eval: a model over a folder of prepared sequences by the online protocol, with the
// metrics of SAGE.md section 7 per sequence, per source and overall.
#include <cstdio>

#include "command.h"
#include "core/runtime.h"
#include "eval/evaluate.h"
#include "io/model_file.h"
#include "model/config.h"
#include "model/model_loading.h"
#include "sage/error.h"

namespace {

struct EvalArgs {
  std::string model, data, split = "test", json, device = "cpu";
  bool no_refiner = false;
  int64_t steps = 0;   // 0: the model's
  int64_t window = 0;  // 0: the model's
  double init_noise_sigma = -1;  // < 0: the model's
  uint64_t seed = 0;
  int64_t batch_size = 1024;
  int64_t max_sequences = 0;
  bool plain = false;  // the modules' own forward instead of the fast path
  bool fp32 = false;   // the fast path without bf16 products
};

// The model file with the evaluation's overrides applied to its configuration.
sage::model::SageModel load_model(const EvalArgs& args, const c10::Device& device) {
  auto file = sage::io::load_model_file(args.model);
  auto config = sage::model::parse_model_config(file.config_json, args.model + "[config]");
  // The window is built into the weights (the decoder treats the N frames as channels).
  if (args.window > 0 && args.window != config.window)
    sage::fail(args.model, "the model was trained with a window of " +
                               std::to_string(config.window) + " frames; --window " +
                               std::to_string(args.window) + " needs a model trained with it");
  if (args.steps > 0) {
    config.diffusion.inference_steps = args.steps;
    config.validate("--steps");
    file.config_json = sage::model::model_config_document(config);
  }
  return sage::model::sage_model_from_file(file, device, args.model);
}

void run(const EvalArgs& args) {
  const bool quiet = sage::cli::global_options().quiet;
  c10::Device device = sage::parse_device(args.device);
  auto model = load_model(args, device);
  const auto& config = model->config();

  sage::model::InferenceOptions options;
  if (args.init_noise_sigma >= 0) options.init_noise_sigma = args.init_noise_sigma;
  options.generator = sage::model::make_generator(args.seed);
  options.batch_size = args.batch_size;
  options.fast = !args.plain;
  options.bf16 = !args.fp32;
  sage::eval::Predictor predictor = [&](const at::Tensor& sparse) {
    auto input = sparse.to(device);
    return args.no_refiner ? model->infer_unrefined(input, options)
                           : model->infer_sequence(input, options);
  };

  sage::eval::EvalOptions eval_options;
  eval_options.split = args.split;
  eval_options.progress = !quiet;
  eval_options.max_sequences = args.max_sequences;
  auto report = sage::eval::evaluate_dataset(args.data, predictor, eval_options);
  report.settings = {{"model", args.model},
                     {"refiner", !args.no_refiner},
                     {"window", config.window},
                     {"steps", config.diffusion.inference_steps},
                     {"init_noise_sigma",
                      args.init_noise_sigma >= 0 ? args.init_noise_sigma
                                                 : config.diffusion.init_noise_sigma},
                     {"seed", args.seed},
                     {"path", args.plain ? "plain" : args.fp32 ? "fast fp32" : "fast bf16"},
                     {"device", device.str()}};
  for (const auto& note : report.notes) std::fprintf(stderr, "sage: note: %s\n", note.c_str());
  std::printf("%s", sage::eval::format_report_table(report).c_str());
  if (!args.json.empty()) {
    sage::eval::write_report_json(args.json, report);
    if (!quiet) std::printf("wrote %s\n", args.json.c_str());
  }
}

sage::cli::CommandRegistrar reg(50, [](CLI::App& app) {
  auto args = std::make_shared<EvalArgs>();
  auto* cmd = app.add_subcommand(
      "eval", "Evaluate a model on prepared sequences (MPJRE, MPJPE, MPJVE, jitter, ...)");
  cmd->add_option("--model", args->model, "Model file (.sage)")->required();
  cmd->add_option("--data", args->data, "Folder of prepared sequences (sage prepare)")
      ->required()->check(CLI::ExistingDirectory);
  cmd->add_option("--split", args->split,
                  "Manifest split to evaluate (all sequences when it has none)")
      ->capture_default_str();
  cmd->add_option("--json", args->json, "Write per-sequence results and the summary as JSON");
  cmd->add_flag("--no-refiner", args->no_refiner, "Evaluate the decoder output before the refiner");
  cmd->add_option("--steps", args->steps, "DDIM inference steps (default: the model's, 5)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--window", args->window,
                  "Window length; must be the model's (checked, default: the model's)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--init-noise-sigma", args->init_noise_sigma,
                  "Scale of the initial diffusion noise (default: the model's; 0 = deterministic)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--seed", args->seed, "Seed of the initial noise")->capture_default_str();
  cmd->add_option("--device", args->device, "cpu, cuda or cuda:N")->capture_default_str();
  cmd->add_option("--batch-size", args->batch_size, "Windows per batch")
      ->check(CLI::PositiveNumber)->capture_default_str();
  cmd->add_option("--max-sequences", args->max_sequences,
                  "Evaluate only the first N sequences (0: all)")->check(CLI::NonNegativeNumber);
  cmd->add_flag("--plain", args->plain,
                 "Run the networks' own forward instead of the fast inference path");
  cmd->add_flag("--fp32", args->fp32,
                "Fast path in float32 only (default: bf16 products where the CPU has them)");
  cmd->callback([args] { run(*args); });
});

}  // namespace
