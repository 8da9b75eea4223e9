// foot_lock_sweep: the foot lock's settings measured on predictions already made. `sage eval
// --prediction-dir DIR` writes each sequence's predicted frames; this replays them under the
// tracked-point lock and the foot lock with every combination of the settings given, scored by
// the evaluation `sage eval` runs (eval/evaluate.h), one row per combination. For choosing the
// lock's defaults (engine/foot_lock.h) on a validation split, without a second inference.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <filesystem>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "eval/evaluate.h"
#include "sage/error.h"

namespace {

namespace fs = std::filesystem;

struct Args {
  std::string data, split = "validation", predictions;
  std::vector<std::string> grid;  // KEY=V1,V2,...
  bool no_ik = false;
};

// The settings a grid may vary, by the names FootLockOptions gives them.
const std::map<std::string, double sage::engine::FootLockOptions::*>& settings() {
  using O = sage::engine::FootLockOptions;
  static const std::map<std::string, double O::*> fields = {{"ankle_height", &O::ankle_height},
                                                            {"toe_height", &O::toe_height},
                                                            {"plant_height", &O::plant_height},
                                                            {"plant_speed", &O::plant_speed},
                                                            {"lift_height", &O::lift_height},
                                                            {"lift_speed", &O::lift_speed},
                                                            {"max_drift", &O::max_drift},
                                                            {"plant_body_share", &O::plant_body_share},
                                                            {"lift_body_share", &O::lift_body_share}};
  return fields;
}

struct Axis {
  std::string key;
  std::vector<double> values;
};

Axis parse_axis(const std::string& text) {
  const auto eq = text.find('=');
  if (eq == std::string::npos) sage::fail("--grid " + text, "expected KEY=V1,V2,...");
  Axis axis{text.substr(0, eq), {}};
  if (axis.key != "release_frames" && !settings().count(axis.key))
    sage::fail("--grid " + text, "unknown setting '" + axis.key + "' (FootLockOptions' names)");
  std::string rest = text.substr(eq + 1);
  for (size_t start = 0; start <= rest.size();) {
    const size_t comma = std::min(rest.find(',', start), rest.size());
    try {
      axis.values.push_back(std::stod(rest.substr(start, comma - start)));
    } catch (const std::exception&) {
      sage::fail("--grid " + text, "'" + rest.substr(start, comma - start) + "' is not a number");
    }
    start = comma + 1;
  }
  return axis;
}

void run(const Args& args) {
  std::vector<Axis> axes;
  for (const auto& g : args.grid) axes.push_back(parse_axis(g));
  std::vector<std::string> notes;
  const auto paths = sage::eval::list_sequences(args.data, args.split, notes);
  // The predictions in the evaluation's order (sorted paths), read once.
  std::vector<at::Tensor> predictions;
  for (const auto& relative : paths) {
    fs::path file = fs::path(args.predictions) / relative;
    file.replace_extension(".npy");
    predictions.push_back(sage::eval::read_prediction(file.string()));
  }
  std::printf("%-60s %6s %7s %7s %7s %6s %6s %6s %6s %6s %7s %7s\n", "settings", "mpjpe", "lowerpe",
              "lowerre", "skate", "gt", "prec", "recall", "bob", "gt_bob", "jitter", "gt_jit");
  std::vector<size_t> index(axes.size(), 0);
  for (;;) {
    sage::eval::EvalOptions options;
    options.split = args.split;
    options.progress = false;
    options.ik = !args.no_ik;
    options.foot_lock = true;
    std::string label;
    for (size_t a = 0; a < axes.size(); ++a) {
      const double v = axes[a].values[index[a]];
      if (axes[a].key == "release_frames")
        options.foot_lock_options.release_frames = int(v);
      else
        options.foot_lock_options.*settings().at(axes[a].key) = v;
      label += axes[a].key + "=" + std::to_string(v).substr(0, 5) + " ";
    }
    sage::engine::validate(options.foot_lock_options, "--grid");
    size_t next = 0;
    auto replay = [&](const at::Tensor&) { return predictions.at(next++); };
    const auto report = sage::eval::evaluate_dataset(args.data, replay, options);
    const auto& m = report.mean;
    std::printf("%-60s %6.2f %7.2f %7.2f %7.2f %6.2f %6.3f %6.3f %6.2f %6.2f %7.1f %7.1f\n", label.c_str(),
                m.mpjpe, m.lowerpe, m.lowerre, m.pred_foot_skate, m.gt_foot_skate, m.contact_precision,
                m.contact_recall, m.pred_float_bob, m.gt_float_bob, m.pred_jitter, m.gt_jitter);
    std::fflush(stdout);
    size_t a = 0;
    while (a < axes.size() && ++index[a] == axes[a].values.size()) index[a++] = 0;
    if (a == axes.size()) break;
  }
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  CLI::App app{
      "foot_lock_sweep: the foot lock's settings (engine/foot_lock.h) on predictions sage eval "
      "--prediction-dir wrote, one row of metrics per combination of the --grid values"};
  app.add_option("--data", args.data, "Folder of prepared sequences (sage prepare)")
      ->required()
      ->check(CLI::ExistingDirectory);
  app.add_option("--split", args.split, "Manifest split")->capture_default_str();
  app.add_option("--prediction-dir", args.predictions, "The folder sage eval --prediction-dir wrote")
      ->required()
      ->check(CLI::ExistingDirectory);
  app.add_option("--grid", args.grid,
                 "KEY=V1,V2,... for each setting to vary (plant_height, plant_speed, lift_height, "
                 "lift_speed, max_drift, plant_body_share, lift_body_share, ankle_height, toe_height, "
                 "release_frames); none: the defaults");
  app.add_flag("--no-ik", args.no_ik, "The foot lock alone, without the tracked-point lock before it");
  try {
    app.parse(argc, argv);
    run(args);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "foot_lock_sweep: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
