// sage infer: full-body rotations (T,132) 6D from a sparse input file (T,54) or a tracker
// recording (.csv/.json, docs/recording-format.md), by the online protocol (20-frame windows,
// then the refiner over the sequence); output .npy, AMASS-style .npz, .bvh or .glb by extension.
#include <cstdio>

#include "command.h"
#include "inference_args.h"
#include "engine/calibration.h"
#include "eval/inference.h"
#include "geometry/ik.h"
#include "model/torch_runtime.h"

namespace {

struct InferArgs {
  std::string model, input, output;
  std::string frame;     // recordings: amass, openxr or unity ("" = the file's, else amass)
  std::string skeleton;  // .npz/.bvh/.glb outputs: the body to place the motion on
  std::string body;      // a body file (sage calibrate): that body scaled to the user
  sage::cli::InferenceArgs inference;
};

void run(const InferArgs& args) {
  sage::eval::InferenceModel model(args.model, sage::parse_device(args.inference.device),
                                   args.inference.steps);
  sage::eval::MotionRequest request;
  request.frame = args.frame;
  request.skeleton = args.skeleton;
  request.body = args.body;
  request.ik = args.inference.ik;
  request.foot_lock = args.inference.foot_lock;
  request.output = args.output;
  request.options = args.inference.options();
  const sage::eval::MotionPrediction prediction = sage::eval::predict_motion(model, args.input, request);
  const auto& input = prediction.input;
  for (const auto& w : input.warnings) std::fprintf(stderr, "sage: warning: %s\n", w.c_str());
  if (args.inference.ik && !prediction.skeleton)
    std::fprintf(stderr,
                 "sage: warning: no skeleton to lock the hands and head on (the model "
                 "carries none and no --skeleton was given): writing the motion as "
                 "predicted\n");
  const auto& skeleton = prediction.skeleton;
  const auto& placement = prediction.placed;
  const bool lock = prediction.locked, foot_lock = prediction.feet_locked;
  if (sage::cli::global_options().quiet) return;
  if (placement) {
    // How well the body fits: the tracked points it reaches, and where its feet end up with the
    // head on the headset.
    const at::Tensor& placed = placement->positions;
    const auto tracked = sage::eval::tracked_positions_from_sparse(input.sparse.to(at::kDouble));
    const auto distance =
        (placed.index_select(1, at::tensor(std::vector<int64_t>(sage::geo::smpl::kObserved.begin(),
                                                                sage::geo::smpl::kObserved.end()),
                                           at::kLong)) -
         tracked)
            .norm(2, -1)
            .mean(0);
    std::printf("tracked points: head %.1f mm, left wrist %.1f mm, right wrist %.1f mm away (mean)\n",
                1000 * distance[0].item<double>(), 1000 * distance[1].item<double>(),
                1000 * distance[2].item<double>());
    std::printf("feet: the lower foot joint %.1f cm above the floor (median; standing: about %.1f cm%s)\n",
                100 * sage::eval::median_foot_height(placed),
                100 * sage::engine::standing_foot_height(sage::geo::body_of(*skeleton)),
                args.body.empty() ? "; sage calibrate and --body fit the body to the user" : "");
  }
  std::printf("wrote %s (%lld frames%s, %s)\n", args.output.c_str(),
              static_cast<long long>(prediction.rotation_6d.size(0)),
              input.segment_starts.size() > 1
                  ? (" in " + std::to_string(input.segment_starts.size()) + " segments").c_str()
                  : "",
              lock ? (foot_lock ? "hands and head locked to the tracked poses, feet to the floor"
                                : "hands and head locked to the tracked poses")
                   : (foot_lock ? "feet locked to the floor" : "as predicted"));
}

sage::cli::CommandRegistrar register_infer(40, [](CLI::App& app) {
  auto args = std::make_shared<InferArgs>();
  auto* cmd = app.add_subcommand(
      "infer", "Full-body motion from a sparse input (T,54) or a tracker recording with a model file");
  cmd->add_option("--model", args->model, "Model file (.sage)")->required();
  sage::cli::add_option(cmd, "-i,--input", args->input,
                        "Sparse input .npy (T,54) feature-major, a prepared sequence .npz (its sparse "
                        "input), or a tracker recording .csv/.json",
                        {})
      ->required();
  sage::cli::add_option(cmd, "-o,--output", args->output,
                        "Output by extension: .npy (T,132) 6D, root then 21 joints; .npz AMASS-style "
                        "(poses, trans); .bvh (y-up, for Blender); .glb glTF 2.0 (skinned body, 60 fps "
                        "animation, y-up, for engines and the web)",
                        {})
      ->required();
  sage::cli::add_option(cmd, "--world", args->frame,
                        "World convention of a recording: amass, openxr or unity (default: the "
                        "file's, else amass)",
                        {"--frame"})
      ->check(CLI::IsMember({"amass", "openxr", "unity"}, CLI::ignore_case));
  cmd->add_option("--skeleton", args->skeleton,
                  "Body for .npz/.bvh/.glb outputs: a prepared sequence, an exported motion or an "
                  "SMPL body model .npz (default: the model file's own, when it has one)")
      ->check(CLI::ExistingFile);
  cmd->add_option("--body", args->body,
                  "Body file from sage calibrate: the body (the model's or --skeleton's) scaled to "
                  "the user, so that with the head on the headset the feet reach the floor")
      ->check(CLI::ExistingFile);
  args->inference.add_to(cmd);
  cmd->callback([args] { run(*args); });
});

}  // namespace
