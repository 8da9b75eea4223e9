// sage infer: full-body rotations (T,132) 6D from a sparse input file (T,54), by the online
// protocol (20-frame windows, then the refiner over the sequence).
#include <cstdio>

#include "command.h"
#include "core/runtime.h"
#include "io/npy.h"
#include "model/model_loading.h"
#include "sage/error.h"

namespace {

struct InferArgs {
  std::string model, input, output, device = "cpu";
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

  sage::io::NpyValue input = sage::io::read_npy(args.input);
  const int64_t width = config.sparse_dim();
  if (input.is_string() || input.tensor.dim() != 2 || input.tensor.size(1) != width ||
      !input.tensor.is_floating_point())
    sage::fail(args.input, "expected a float array of shape (T," + std::to_string(width) +
                               ") (sparse input, feature-major), got dtype " + input.dtype);
  if (input.tensor.size(0) == 0) sage::fail(args.input, "the sequence has no frames");

  sage::model::InferenceOptions options;
  if (args.init_noise_sigma >= 0) options.init_noise_sigma = args.init_noise_sigma;
  options.generator = sage::model::make_generator(args.seed);
  options.batch_size = args.batch_size;
  options.fast = !args.plain;
  options.bf16 = !args.fp32;
  at::Tensor rotations = model->infer_sequence(input.tensor.to(torch::kFloat), options);
  sage::io::write_npy(args.output, rotations.to(torch::kCPU).contiguous());
  if (!sage::cli::global_options().quiet)
    std::printf("wrote %s (%lld frames x %lld)\n", args.output.c_str(),
                static_cast<long long>(rotations.size(0)), static_cast<long long>(rotations.size(1)));
}

sage::cli::CommandRegistrar reg(40, [](CLI::App& app) {
  auto args = std::make_shared<InferArgs>();
  auto* cmd = app.add_subcommand(
      "infer", "Full-body rotations (T,132 6D) from a sparse input (T,54) with a model file");
  cmd->add_option("--model", args->model, "Model file (.sage)")->required();
  cmd->add_option("--input", args->input, "Sparse input .npy (T,54), feature-major")->required();
  cmd->add_option("--output", args->output, "Output .npy (T,132): root then 21 joints, 6D")
      ->required();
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
