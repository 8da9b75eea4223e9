// sage eval: a model over a folder of prepared sequences by the online protocol, with the
// metrics of SAGE.md section 7 and the foot metrics per sequence, per source, per group of
// names (--group-by) and overall.
#include <algorithm>
#include <cstdio>
#include <filesystem>

#include "command.h"
#include "core/files.h"
#include "inference_args.h"
#include "model/torch_runtime.h"
#include "eval/evaluate.h"
#include "eval/export.h"
#include "eval/inference.h"
#include "render/render.h"
#include "sage/error.h"

namespace {

struct EvalArgs {
  std::string model, data, split = "test", json;
  std::string json_ik;      // the same predictions locked by IK, a second report
  std::string json_locks;   // the same predictions with IK and the foot lock, a third
  std::string predictions;  // folder for each sequence's predicted frames (.npy)
  std::string group_by;     // regular expression: a breakdown by the kind in each name
  int64_t window = 0;       // 0: the model's
  int64_t max_sequences = 0;
  sage::cli::InferenceArgs inference;
  std::vector<std::string> render;  // N DIR: GIFs of the N sequences with the largest MPJPE
};

// Ground truth beside the prediction for the `count` sequences with the largest MPJPE, as
// DIR/<rank>_<sequence>.gif (predicted again: the evaluation keeps no predictions).
void render_worst(const sage::eval::EvalReport& report, const sage::eval::Predictor& predictor,
                  const std::string& data_dir, int64_t count, const std::string& out_dir, bool ik,
                  bool foot_lock, bool quiet) {
  namespace fs = std::filesystem;
  std::vector<const sage::eval::SequenceResult*> order;
  for (const auto& r : report.sequences) order.push_back(&r);
  std::sort(order.begin(), order.end(), [](auto* a, auto* b) { return a->metrics.mpjpe > b->metrics.mpjpe; });
  if (int64_t(order.size()) > count) order.resize(size_t(count));
  fs::create_directories(out_dir);
  for (size_t i = 0; i < order.size(); ++i) {
    const std::string path = (fs::path(data_dir) / order[i]->path).string();
    auto sequence = sage::data::read_sequence(path);
    at::Tensor prediction = predictor(sequence.sparse).to(at::kCPU);
    if (ik) prediction = sage::eval::lock_to_sparse(sequence.skeleton, prediction, sequence.sparse);
    if (foot_lock)
      prediction = sage::eval::lock_feet_to_floor(sequence.skeleton, prediction, sequence.sparse);
    const std::string gif = (fs::path(out_dir) / (std::to_string(i + 1) + "_" +
                                                  fs::path(order[i]->path).stem().string() + ".gif"))
                                .string();
    sage::render::render_comparison_gif(sequence, prediction, gif);
    if (!quiet) std::printf("rendered %s (MPJPE %.2f cm)\n", gif.c_str(), order[i]->metrics.mpjpe);
  }
}

// The model file with the evaluation's overrides applied to its configuration.
sage::eval::InferenceModel load_model(const EvalArgs& args, const c10::Device& device) {
  sage::eval::InferenceModel model(args.model, device, args.inference.steps);
  // The window is built into the weights (the decoder treats the N frames as channels).
  if (args.window > 0 && args.window != model.config().window)
    sage::fail(args.model, "the model was trained with a window of " + std::to_string(model.config().window) +
                               " frames; --window " + std::to_string(args.window) +
                               " needs a model trained with it");
  return model;
}

// --render N DIR: the count, checked before the evaluation runs.
int64_t render_count(const EvalArgs& args) {
  if (args.render.empty()) return 0;
  size_t used = 0;
  int64_t count = -1;
  try {
    count = std::stoll(args.render[0], &used);
  } catch (const std::exception&) {
  }
  if (count < 1 || used != args.render[0].size())
    sage::fail("--render",
               "expected a positive number of sequences then a folder, got '" + args.render[0] + "'");
  return count;
}

void run(const EvalArgs& args) {
  sage::InputFiles inputs(sage::eval::dataset_files(args.data));
  inputs.add(args.model);
  sage::require_not_an_input(args.json, inputs, "--json");
  sage::require_not_an_input(args.json_ik, inputs, "--json-ik");
  sage::require_not_an_input(args.json_locks, inputs, "--json-locks");
  if ((!args.json_ik.empty() || !args.json_locks.empty()) && (args.inference.ik || args.inference.foot_lock))
    sage::fail(args.json_ik.empty() ? "--json-locks" : "--json-ik",
               "needs the plain report (drop --ik and --foot-lock)");
  const int64_t render = render_count(args);
  if (!args.group_by.empty())
    sage::eval::group_pattern(args.group_by, "--group-by");  // before the model loads
  const bool quiet = sage::cli::global_options().quiet;
  c10::Device device = sage::parse_device(args.inference.device);
  auto model = load_model(args, device);
  const auto& config = model.config();

  sage::model::InferenceOptions options = args.inference.options();
  // With --json-ik or --json-locks the predictions are kept and evaluated again under the locks:
  // the same numbers as a separate --ik run (same seed, same order) for a fraction of the
  // inference.
  std::vector<at::Tensor> kept;
  size_t replayed = 0;
  bool replay = false;
  sage::eval::Predictor predictor = [&](const at::Tensor& sparse) {
    if (replay) return kept.at(replayed++);
    at::Tensor prediction = model.infer_sequence(sparse, options);
    if (!args.json_ik.empty() || !args.json_locks.empty()) kept.push_back(prediction.to(at::kCPU));
    return prediction;
  };

  sage::eval::EvalOptions eval_options;
  eval_options.split = args.split;
  eval_options.progress = !quiet;
  eval_options.max_sequences = args.max_sequences;
  eval_options.ik = args.inference.ik;
  eval_options.foot_lock = args.inference.foot_lock;
  eval_options.predictions_dir = args.predictions;
  eval_options.group_by = args.group_by;
  auto report = sage::eval::evaluate_dataset(args.data, predictor, eval_options);
  report.settings = {
      {"model", args.model},
      {"refiner", model.refines(options)},
      {"smoothing", model.smooths(options)},
      {"ik", args.inference.ik},
      {"foot_lock", args.inference.foot_lock},
      {"window", config.window},
      {"steps", config.diffusion.inference_steps},
      {"init_noise_sigma", options.init_noise_sigma.value_or(config.diffusion.init_noise_sigma)},
      {"seed", args.inference.seed},
      {"backend", args.inference.backend_name()},
      {"device", device.str()}};
  for (const auto& note : report.notes) std::fprintf(stderr, "sage: note: %s\n", note.c_str());
  std::printf("%s%s", sage::eval::format_report_table(report).c_str(),
              sage::eval::format_group_table(report).c_str());
  if (!args.json.empty()) {
    sage::eval::write_report_json(args.json, report);
    if (!quiet) std::printf("wrote %s\n", args.json.c_str());
  }
  // The kept predictions evaluated again under the locks, reported as `title` into `path`.
  auto replay_locked = [&](bool foot_lock, const std::string& path, const char* title) {
    replay = true;
    replayed = 0;
    eval_options.ik = true;
    eval_options.foot_lock = foot_lock;
    eval_options.predictions_dir.clear();  // the same frames, written once
    auto locked = sage::eval::evaluate_dataset(args.data, predictor, eval_options);
    for (size_t i = 0; i < locked.sequences.size(); ++i)  // the inference ran once, for all
      locked.sequences[i].predict_seconds = report.sequences[i].predict_seconds;
    locked.predict_seconds = report.predict_seconds;
    locked.settings = report.settings;
    locked.settings["ik"] = true;
    locked.settings["foot_lock"] = foot_lock;
    std::printf("%s:\n%s%s", title, sage::eval::format_report_table(locked).c_str(),
                sage::eval::format_group_table(locked).c_str());
    sage::eval::write_report_json(path, locked);
    if (!quiet) std::printf("wrote %s\n", path.c_str());
    replay = false;  // --render predicts again
  };
  if (!args.json_ik.empty()) replay_locked(false, args.json_ik, "with the tracked-point lock (IK)");
  if (!args.json_locks.empty())
    replay_locked(true, args.json_locks, "with the tracked-point lock (IK) and the foot lock");
  if (render > 0)
    render_worst(report, predictor, args.data, render, args.render[1], args.inference.ik,
                 args.inference.foot_lock, quiet);
}

sage::cli::CommandRegistrar register_eval(50, [](CLI::App& app) {
  auto args = std::make_shared<EvalArgs>();
  auto* cmd = app.add_subcommand(
      "eval", "Evaluate a model on prepared sequences (MPJRE, MPJPE, MPJVE, jitter, foot skating, ...)");
  cmd->add_option("--model", args->model, "Model file (.sage)")->required();
  cmd->add_option("--data", args->data, "Folder of prepared sequences (sage prepare)")
      ->required()
      ->check(CLI::ExistingDirectory);
  cmd->add_option("--split", args->split, "Manifest split to evaluate (all sequences when it has none)")
      ->capture_default_str();
  cmd->add_option("--json", args->json, "Write per-sequence results and the summary as JSON");
  cmd->add_option("--json-ik", args->json_ik,
                  "Also evaluate the same predictions with the tracked-point lock (as --ik) and "
                  "write that report here: both reports for one inference");
  cmd->add_option("--json-locks", args->json_locks,
                  "Also evaluate the same predictions with both locks, the tracked-point lock and "
                  "the foot lock (as sage infer and the tracker apply them), and write that report here");
  sage::cli::add_option(cmd, "--prediction-dir", args->predictions,
                        "Write each sequence's predicted frames ((T,132) 6D, before IK) as DIR/<name>.npy, "
                        "for sage metrics or your own analysis",
                        {"--predictions"});
  cmd->add_option("--window", args->window,
                  "Window length; must be the model's (checked, default: the model's)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--group-by", args->group_by,
                  "REGEX: also break the results down by group, the first capture group of REGEX "
                  "(else the whole match) in each sequence's path, 'other' where it does not match; "
                  "e.g. 'dataset-\\d+_([a-z-]+)_' for the kind of Bandai-Namco motion");
  args->inference.ik = args->inference.foot_lock = false;
  args->inference.add_to(cmd);
  cmd->add_option("--max-sequences", args->max_sequences, "Evaluate only the first N sequences (0: all)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--render", args->render,
                  "N DIR: render ground truth beside prediction (GIF) for the N sequences with "
                  "the largest MPJPE into DIR")
      ->expected(2);
  cmd->callback([args] { run(*args); });
});

}  // namespace
