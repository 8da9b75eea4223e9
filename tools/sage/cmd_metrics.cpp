// sage metrics: the evaluation metrics of one prepared sequence against a prediction file.
#include <cstdio>
#include <filesystem>

#include "command.h"
#include "core/files.h"
#include "data/sequence.h"
#include "eval/evaluate.h"
#include "sage/error.h"

namespace {

struct MetricsArgs {
  std::string data, prediction, json;
};

void run(const MetricsArgs& args) {
  sage::require_not_an_input(args.json, {args.data, args.prediction}, "--json");
  auto sequence = sage::data::read_sequence(args.data);
  auto prediction = sage::eval::read_prediction(args.prediction);
  auto rotations = sage::eval::prediction_to_rotations(prediction, sequence.num_frames(), args.prediction);
  sage::eval::EvalReport report;
  report.data_dir = args.data;
  report.split = "";
  sage::eval::SequenceResult result;
  result.path = std::filesystem::path(args.data).filename().string();
  result.source = sequence.source;
  result.frames = sequence.num_frames();
  result.metrics = sage::eval::evaluate_sequence(sequence, rotations, args.data);
  report.frames = result.frames;
  report.mean = result.metrics;
  report.sequences.push_back(result);
  report.settings["prediction"] = args.prediction;
  std::printf("%s", sage::eval::format_report_table(report).c_str());
  if (!args.json.empty()) {
    sage::eval::write_report_json(args.json, report);
    if (!sage::cli::global_options().quiet) std::printf("wrote %s\n", args.json.c_str());
  }
}

sage::cli::CommandRegistrar register_metrics(60, [](CLI::App& app) {
  auto args = std::make_shared<MetricsArgs>();
  auto* cmd = app.add_subcommand(
      "metrics",
      "Evaluation metrics (MPJRE, MPJPE, MPJVE, jitter, foot skating...) of one prepared sequence "
      "against a prediction (.npy (T,132) 6D or (T,66) axis-angle, or .npz poses)");
  sage::cli::add_option(cmd, "--gt", args->data,
                        "Ground truth: the prepared sequence (.npz from sage prepare)", {"--data"})
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--prediction", args->prediction, "Predicted local rotations")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--json", args->json, "Also write the metrics as JSON");
  cmd->callback([args] { run(*args); });
});

}  // namespace
