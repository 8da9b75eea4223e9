// sage infer: full-body rotations (T,132) 6D from a sparse input file (T,54) or a tracker
// recording (.csv/.json, docs/recording-format.md), by the online protocol (20-frame windows,
// then the refiner over the sequence); output .npy, AMASS-style .npz or .bvh by extension.
#include <cstdio>

#include "command.h"
#include "core/runtime.h"
#include "eval/export.h"
#include "io/npy.h"
#include "model/model_loading.h"
#include "sage/error.h"

namespace {

struct InferArgs {
  std::string model, input, output, device = "cpu";
  std::string frame;     // recordings: amass, openxr or unity ("" = the file's, else amass)
  std::string skeleton;  // .npz/.bvh outputs: the body to place the motion on
  double init_noise_sigma = -1;  // < 0: the model's configuration
  uint64_t seed = 0;
  int64_t batch_size = 1024;
  bool plain = false;  // the modules' own forward instead of the fast path
  bool fp32 = false;   // the fast path without bf16 products
};

void run(const InferArgs& args) {
  c10::Device device = sage::parse_device(args.device);
  sage::model::SageModel model = sage::model::load_sage_model(args.model, device);
  const auto& config = model->config();

  sage::eval::motion_format_for(args.output);  // an unknown extension fails before inference
  auto input = sage::eval::read_sparse_input(args.input, args.frame, config.window);
  for (const auto& w : input.warnings) std::fprintf(stderr, "sage: warning: %s\n", w.c_str());
  if (input.sparse.size(1) != config.sparse_dim())
    sage::fail(args.input, "the model expects " + std::to_string(config.sparse_dim()) +
                               " sparse features per frame, the input has " +
                               std::to_string(input.sparse.size(1)));

  sage::model::InferenceOptions options;
  if (args.init_noise_sigma >= 0) options.init_noise_sigma = args.init_noise_sigma;
  options.generator = sage::model::make_generator(args.seed);
  options.batch_size = args.batch_size;
  options.fast = !args.plain;
  options.bf16 = !args.fp32;
  at::Tensor rotations = model->infer_sequence(input.sparse, options).to(torch::kCPU);
  sage::eval::write_prediction(args.output, rotations, input.head_positions, args.skeleton,
                               input.fps);
  if (!sage::cli::global_options().quiet)
    std::printf("wrote %s (%lld frames x %lld)\n", args.output.c_str(),
                static_cast<long long>(rotations.size(0)), static_cast<long long>(rotations.size(1)));
}

sage::cli::CommandRegistrar reg(40, [](CLI::App& app) {
  auto args = std::make_shared<InferArgs>();
  auto* cmd = app.add_subcommand(
      "infer", "Full-body motion from a sparse input (T,54) or a tracker recording with a model file");
  cmd->add_option("--model", args->model, "Model file (.sage)")->required();
  cmd->add_option("--input", args->input,
                  "Sparse input .npy (T,54) feature-major, or a tracker recording .csv/.json")
      ->required();
  cmd->add_option("--output", args->output,
                  "Output by extension: .npy (T,132) 6D, root then 21 joints; .npz AMASS-style "
                  "(poses, trans); .bvh (y-up, for Blender)")
      ->required();
  cmd->add_option("--frame", args->frame,
                  "World convention of a recording: amass, openxr or unity (default: the "
                  "file's, else amass)")
      ->check(CLI::IsMember({"amass", "openxr", "unity"}, CLI::ignore_case));
  cmd->add_option("--skeleton", args->skeleton,
                  "Body for .npz/.bvh outputs: a prepared sequence, an exported motion or an "
                  "SMPL body model .npz")
      ->check(CLI::ExistingFile);
  cmd->add_option("--init-noise-sigma", args->init_noise_sigma,
                  "Scale of the initial diffusion noise (default: the model's, 0.01; 0 = "
                  "deterministic)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--device", args->device, "cpu, cuda or cuda:N")->capture_default_str();
  cmd->add_option("--seed", args->seed, "Seed of the initial noise")->capture_default_str();
  cmd->add_option("--batch-size", args->batch_size, "Windows per batch")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_flag("--plain", args->plain,
                 "Run the networks' own forward instead of the fast inference path");
  cmd->add_flag("--fp32", args->fp32,
                "Fast path in float32 only (default: bf16 products where the CPU has them)");
  cmd->callback([args] { run(*args); });
});

}  // namespace
