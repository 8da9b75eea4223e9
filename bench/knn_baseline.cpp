// knn_baseline: a nearest-neighbour floor for the model's numbers. Every frame of a held-out split
// takes the mean pose of its k nearest training frames by the three tracked points
// (eval/knn_baseline.h), and is scored by the evaluation `sage eval` runs (eval/evaluate.h): the
// same sequences, the same metrics, the same tables and JSON report.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "core/files.h"
#include "core/progress.h"
#include "data/sequence.h"
#include "eval/evaluate.h"
#include "eval/knn_baseline.h"
#include "model/torch_runtime.h"
#include "sage/error.h"

namespace {

namespace fs = std::filesystem;

struct Args {
  std::string data, split = "test", train_split = "train", json, group_by;
  int64_t max_sequences = 0, stride = 1;
  int threads = 1;  // LibTorch's; the products run on the BLAS library's own threads
  bool plain_mean = false, foot_lock = false;
  sage::eval::KnnOptions knn;
};

// The training split's sequences, read once: their sparse inputs and local rotations for the
// lookup, and the head forward axis their joints vote for.
struct Training {
  std::vector<at::Tensor> sparse, rotations;
  at::Tensor head_forward;
  int64_t frames = 0;
};

Training read_training(const Args& args) {
  std::vector<std::string> notes;
  auto paths = sage::eval::list_sequences(args.data, args.train_split, notes);
  // A fallback to every sequence would put the evaluated ones among the neighbours.
  if (!notes.empty()) sage::fail("--train-split", notes.front());
  Training training;
  auto votes = at::zeros({3}, at::kDouble);
  sage::Progress progress("train", int64_t(paths.size()), "seq");
  for (const auto& relative : paths) {
    auto sequence = sage::data::read_sequence((fs::path(args.data) / relative).string());
    votes += sage::eval::head_forward_votes(sequence);
    training.sparse.push_back(sequence.sparse);
    training.rotations.push_back(sequence.rotation_local);
    training.frames += sequence.num_frames();
    progress.advance();
  }
  progress.finish();
  const double agreement = votes.norm().item<double>() / double(std::max<int64_t>(training.frames, 1));
  training.head_forward = votes / votes.norm();
  auto axis = training.head_forward.accessor<double, 1>();
  std::fprintf(stderr,
               "knn_baseline: %zu training sequences, %lld frames; head forward axis (%.3f, %.3f, %.3f) in "
               "the head's frame (agreement %.2f)\n",
               paths.size(), (long long)training.frames, axis[0], axis[1], axis[2], agreement);
  return training;
}

void run(const Args& args) {
  if (!args.json.empty()) sage::require_not_an_input(args.json, {args.data}, "--json");
  if (!args.group_by.empty()) sage::eval::group_pattern(args.group_by, "--group-by");
  if (args.split == args.train_split)
    std::fprintf(stderr,
                 "knn_baseline: note: evaluating the training split itself (memory, not a baseline)\n");
  sage::configure_threads(args.threads);
  auto knn = args.knn;
  knn.distance_weighted = !args.plain_mean;
  const Training training = read_training(args);
  const sage::eval::KnnBaseline baseline(knn, training.head_forward, training.sparse, training.rotations,
                                         args.stride);
  const sage::eval::Predictor predictor = [&](const at::Tensor& sparse) { return baseline.predict(sparse); };

  sage::eval::EvalOptions options;
  options.split = args.split;
  options.max_sequences = args.max_sequences;
  options.group_by = args.group_by;
  options.foot_lock = args.foot_lock;
  auto report = sage::eval::evaluate_dataset(args.data, predictor, options);
  const auto& w = knn.weights;
  report.settings = {{"model", "knn_baseline"},
                     {"train_split", args.train_split},
                     {"train_frames", baseline.frames()},
                     {"stride", args.stride},
                     {"k", knn.k},
                     {"distance_weighted", knn.distance_weighted},
                     {"foot_lock", args.foot_lock},
                     {"past_offsets", knn.past_offsets},
                     {"weights",
                      {{"position", w.position},
                       {"rotation", w.rotation},
                       {"velocity", w.velocity},
                       {"spin", w.spin},
                       {"past", w.past}}},
                     {"head_forward",
                      {training.head_forward[0].item<double>(), training.head_forward[1].item<double>(),
                       training.head_forward[2].item<double>()}}};
  for (const auto& note : report.notes) std::fprintf(stderr, "knn_baseline: note: %s\n", note.c_str());
  std::printf("%s%s", sage::eval::format_report_table(report).c_str(),
              sage::eval::format_group_table(report).c_str());
  if (!args.json.empty()) {
    sage::eval::write_report_json(args.json, report);
    std::printf("wrote %s\n", args.json.c_str());
  }
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  auto& w = args.knn.weights;
  CLI::App app{
      "knn_baseline: the k nearest training frames by head and wrist poses (position and heading "
      "invariant) as a prediction, scored like sage eval"};
  app.add_option("--data", args.data, "Folder of prepared sequences with a manifest (sage prepare)")
      ->required()
      ->check(CLI::ExistingDirectory);
  app.add_option("--split", args.split, "Manifest split to evaluate")->capture_default_str();
  app.add_option("--train-split", args.train_split, "Manifest split the neighbours come from")
      ->capture_default_str();
  app.add_option("--k", args.knn.k, "Neighbours per frame")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_option("--json", args.json, "Write per-sequence results and the summary as JSON");
  app.add_option("--group-by", args.group_by,
                 "REGEX: also break the results down by the first capture group of REGEX in each "
                 "path, e.g. 'dataset-\\d+_([a-z-]+)_'");
  app.add_option("--max-sequences", args.max_sequences, "Evaluate only the first N sequences (0: all)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--stride", args.stride, "Use every N-th training frame (less memory and time)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_option("--past", args.knn.past_offsets,
                 "Frames back whose tracked positions join the feature (motion context), e.g. --past 5 10")
      ->check(CLI::PositiveNumber);
  app.add_flag("--foot-lock", args.foot_lock,
               "Hold planted feet and keep soles above the floor before the metrics, as sage eval "
               "--foot-lock does (off: the published protocol)");
  app.add_flag("--plain-mean", args.plain_mean, "Average the neighbours equally (default: by 1/distance)");
  app.add_option("--position-weight", w.position, "Weight of the wrist positions and head height (m)")
      ->capture_default_str();
  app.add_option("--rotation-weight", w.rotation, "Weight of the three rotations (6D)")
      ->capture_default_str();
  app.add_option("--velocity-weight", w.velocity, "Weight of the three velocities (m/s)")
      ->capture_default_str();
  app.add_option("--spin-weight", w.spin, "Weight of the three rotation changes (about rad/s)")
      ->capture_default_str();
  app.add_option("--past-weight", w.past, "Weight of the past positions (m)")->capture_default_str();
  app.add_option("-j,--threads", args.threads,
                 "LibTorch CPU threads (0: all cores); the distance products use the BLAS library's own "
                 "threads, which a second team of busy-waiting threads slows several times")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  try {
    app.parse(argc, argv);
    run(args);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const sage::Error& e) {
    std::fprintf(stderr, "knn_baseline: error: %s\n", e.what());
    return 1;
  } catch (const c10::Error& e) {
    std::fprintf(stderr, "knn_baseline: error: %s\n", e.what_without_backtrace());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "knn_baseline: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
