#include "inference_args.h"

#include "command.h"
#include "engine/backend.h"

namespace sage::cli {

void InferenceArgs::add_to(CLI::App* cmd) {
  cmd->add_option("--init-noise-sigma", init_noise_sigma,
                  "Scale of the initial diffusion noise (default: the model's, 0.01; 0 = "
                  "deterministic; at most 10, as in the tracker)")
      ->check(finite_number() & CLI::Range(0.0, engine::kMaxInitNoiseSigma));
  cmd->add_option("--device", device, "cpu, cuda or cuda:N")->capture_default_str();
  cmd->add_option("--seed", seed, "Seed of the initial noise")->capture_default_str();
  cmd->add_option("--steps", steps, "DDIM inference steps (default: the model's)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--batch-size", batch_size, "Windows per batch")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  std::vector<std::string> backends = engine::backend_choices();  // the engine's, and the reference
  backends.push_back("libtorch");
  cmd->add_option(
         "--backend", backend,
         "The engine's backend on the CPU: " + engine::backend_choices_listed() +
             " (auto: the fastest this CPU runs that keeps the model's weights, so never avx512-q7, whose "
             "DiT weights are 7-bit); libtorch: the networks' LibTorch forward (the "
             "reference)")
      ->check(CLI::IsMember(backends))
      ->capture_default_str();
  auto* off = cmd->add_flag("--no-refiner", no_refiner,
                            "Skip the refiner: the decoder's frames as they are (default: the "
                            "model's choice, model.refiner.on_by_default)");
  cmd->add_flag("--refiner", refiner, "Run the refiner even where the model ships it off")->excludes(off);
  cmd->add_flag("--no-smoothing", no_smoothing,
                "Skip the model's output smoothing (model.smoothing: a causal low-pass of the "
                "pelvis, spine and leg rotations, where the model has one)");
  const std::string by_default = ik ? "on by default" : "off by default, the published protocol";
  cmd->add_flag("--ik,!--no-ik", ik,
                "The tracked-point lock: IK puts the wrists and head on their tracked poses (" + by_default +
                    "; --no-ik: the body as the network predicts it)");
  cmd->add_flag("--foot-lock,!--no-foot-lock", foot_lock,
                "The foot lock, after the tracked-point lock: a planted foot stays where it landed until it "
                "lifts, and no sole goes under the floor at height 0 (" +
                    std::string(foot_lock ? "on by default" : "off by default") +
                    "; --no-foot-lock: the legs as predicted)");
}

model::InferenceOptions InferenceArgs::options() const {
  model::InferenceOptions options;
  if (init_noise_sigma >= 0) options.init_noise_sigma = init_noise_sigma;
  options.generator = model::make_generator(seed);
  options.batch_size = batch_size;
  options.backend = backend;
  if (no_refiner) options.refine = false;
  if (refiner) options.refine = true;
  options.smooth = !no_smoothing;
  return options;
}

std::string InferenceArgs::backend_name() const {
  if (backend == "libtorch" || device != "cpu") return "libtorch";  // CUDA runs the modules
  return engine::backend_name(engine::resolve_backend(backend, "--backend"));
}

}  // namespace sage::cli
