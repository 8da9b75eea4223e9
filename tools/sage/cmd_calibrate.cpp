// sage calibrate: the user's body from a few seconds of tracked poses standing (or in a
// T-pose), written as a body file that `sage infer --body`, TrackerOptions::body_path and
// sage_options.body_path take (engine/calibration.h).
#include <cstdio>
#include <cstdlib>

#include "command.h"
#include "core/files.h"
#include "engine/calibration.h"
#include "eval/export.h"
#include "geometry/ik.h"
#include "format/model_archive.h"
#include "sage/error.h"

namespace {

struct CalibrateArgs {
  std::string input, output, model = "models/sage-small.sage", skeleton, frame;
  double seconds = 0;  // 0: the whole input
};

void run(const CalibrateArgs& args) {
  sage::require_not_an_input(args.output, {args.input, args.model, args.skeleton}, "--output");
  const auto skeleton = sage::eval::prediction_skeleton(
      args.skeleton, sage::eval::skeleton_from_model_meta(
                         sage::format::read_model_header(args.model).meta_json, args.model));
  if (!skeleton)
    sage::fail(args.model, "the model file carries no body (meta.skeleton_offsets): give --skeleton");
  const auto input = sage::eval::read_sparse_input(args.input, args.frame, 1);
  for (const auto& w : input.warnings) std::fprintf(stderr, "sage: warning: %s\n", w.c_str());
  at::Tensor tracked = sage::eval::tracked_positions_from_sparse(input.sparse.to(at::kDouble));
  if (args.seconds > 0 && args.seconds * input.fps + 1 < double(tracked.size(0)))
    tracked = tracked.narrow(0, 0, int64_t(args.seconds * input.fps) + 1);
  tracked = tracked.contiguous();
  const int64_t T = tracked.size(0);
  std::vector<sage::engine::Vec3> points[3];
  const double* p = tracked.data_ptr<double>();
  for (int64_t t = 0; t < T; ++t)
    for (int d = 0; d < 3; ++d, p += 3) points[d].push_back({p[0], p[1], p[2]});
  const sage::engine::BodyCalibration c =
      sage::engine::calibrate_body(sage::geo::body_of(*skeleton, args.model.c_str()), points[0].data(),
                                   points[1].data(), points[2].data(), T, args.input);
  sage::write_file_atomic(args.output, sage::engine::body_file_json(c, args.model, args.input));
  if (sage::cli::global_options().quiet) return;
  std::printf(
      "head %.3f m above the floor over %lld frames: the body x%.3f of the model's (standing "
      "head height %.3f m), about %.2f m tall\n",
      c.head_height, static_cast<long long>(c.samples), c.scale, c.model_head_height, c.height);
  if (c.arms_measured)
    std::printf("arms: wrists %.3f m apart in a T-pose (the model's %.3f m): arms x%.3f\n", c.wrist_span,
                c.model_wrist_span, c.arm_scale);
  else
    std::printf("arms: not measured (wrists at most %.3f m apart, no T-pose): scaled with the body\n",
                c.wrist_span);
  std::printf("wrote %s\n", args.output.c_str());
}

sage::cli::CommandRegistrar register_calibrate(38, [](CLI::App& app) {
  auto args = std::make_shared<CalibrateArgs>();
  auto* cmd =
      app.add_subcommand("calibrate",
                         "The user's body (height, arm span, eye height) from a few seconds of tracked "
                         "poses standing or in a T-pose, as a body file for infer --body and the tracker");
  sage::cli::add_option(cmd, "-i,--input", args->input,
                        "Tracker recording .csv/.json (floor at height 0), a sparse input .npy or a "
                        "prepared sequence .npz: the user standing upright, best in a T-pose (arms out)",
                        {"input"})
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("-o,--output", args->output, "Body file to write (.json)")->required();
  cmd->add_option("--model", args->model, "Model file whose body is scaled")
      ->capture_default_str()
      ->check(CLI::ExistingFile);
  cmd->add_option("--skeleton", args->skeleton,
                  "Body to scale instead of the model's: a prepared sequence, an exported motion or "
                  "an SMPL body model .npz")
      ->check(CLI::ExistingFile);
  sage::cli::add_option(cmd, "--world", args->frame,
                        "World convention of a recording: amass, openxr or unity (default: the file's, "
                        "else amass)",
                        {"--frame"})
      ->check(CLI::IsMember({"amass", "openxr", "unity"}, CLI::ignore_case));
  // A day at most: no standing takes longer, and the limit reads plainly in the message.
  const CLI::Validator at_most_a_day(
      [](std::string& text) {
        const double v = std::strtod(text.c_str(), nullptr);
        return v >= 0 && v <= 86400 ? std::string() : "expected 0 to 86400 seconds (0: all), got " + text;
      },
      "0..86400");
  cmd->add_option("--seconds", args->seconds, "Use only the first SECONDS of the input (0: all)")
      ->capture_default_str()
      ->check(sage::cli::finite_number() & at_most_a_day);
  cmd->callback([args] { run(*args); });
});

}  // namespace
