// sage import-official DIR -o MODEL: the released SAGE checkpoints (PyTorch torch.save files,
// read without Python) checked against the model of a preset and written as one model file.
#include <nlohmann/json.hpp>

#include <cstdio>
#include <filesystem>

#include "command.h"
#include "io/model_file.h"
#include "io/torch_checkpoint.h"
#include "engine/body.h"
#include "engine/config.h"
#include "model/model_loading.h"
#include "model/sage_model.h"
#include "model/state_dict.h"
#include "sage/error.h"

namespace {

struct ImportArgs {
  std::string dir, output, preset = "sage", body;
  bool half = false;
};

// One state dict of the release: the file, where inside it, and the submodule it fills.
struct Source {
  const char* file;       // relative to DIR
  const char* key;        // the entry holding the state dict; or the file is the state dict
  const char* submodule;  // SageModel child (the model file's key prefix)
};

// The released layout. The vqvae and refiner files are plain state dicts in the release;
// the "state_dict" key also accepts them wrapped as training checkpoints usually are.
const Source kSources[] = {
    {"upper_vqvae/best.pth.tar", "state_dict", "vqvae_upper"},
    {"lower_vqvae/best.pth.tar", "state_dict", "vqvae_lower"},
    {"decoder/best.pth.tar", "upper_state_dict", "diffusion_upper"},
    {"decoder/best.pth.tar", "lower_state_dict", "diffusion_lower"},
    {"decoder/best.pth.tar", "decoder_state_dict", "decoder"},
    {"refiner/best.pth.tar", "state_dict", "refiner"},
};

torch::nn::Module& child(sage::model::SageModelImpl& model, const std::string& name) {
  for (const auto& c : model.named_children())
    if (c.key() == name) return *c.value();
  sage::fail("SageModel", "has no submodule '" + name + "'");
}

int64_t count_elements(const std::vector<torch::Tensor>& tensors) {
  int64_t n = 0;
  for (const auto& t : tensors) n += t.numel();
  return n;
}

// The model file's body (meta skeleton_parents and skeleton_offsets, as `sage train all` writes
// them), in SMPL's rest: the frames the released rotations are relative to.
nlohmann::json body_meta(const sage::engine::Body& body) {
  nlohmann::json offsets = nlohmann::json::array();
  for (const auto& o : body.offsets) offsets.push_back({o[0], o[1], o[2]});
  return {{"skeleton_parents", body.parents}, {"skeleton_offsets", offsets}};
}

void run(const ImportArgs& args) {
  const bool quiet = sage::cli::global_options().quiet;
  // Read first: a bad body file fails before the large checkpoints are.
  const sage::engine::Body body = args.body.empty()
                                      ? sage::engine::default_smpl_rest_body()
                                      : sage::engine::in_smpl_rest(sage::engine::read_body(args.body));
  sage::engine::ModelConfig config = sage::engine::load_model_config(args.preset);
  sage::model::SageModel model(config);

  std::string loaded_file;
  sage::io::TorchValuePtr root;
  for (const Source& source : kSources) {
    std::string path = (std::filesystem::path(args.dir) / source.file).string();
    if (path != loaded_file) {  // the decoder file holds three state dicts
      root = sage::io::load_torch_checkpoint(path);
      loaded_file = path;
    }
    sage::io::StateDict state = sage::io::find_state_dict(*root, path, {source.key});
    torch::nn::Module& target = child(*model, source.submodule);
    sage::model::load_state_dict(target, state,
                                 root->find(source.key) ? path + "[" + source.key + "]" : path);
    if (!quiet)
      std::printf("%-16s %4zu tensors, %11lld parameters  from %s\n", source.submodule, state.size(),
                  static_cast<long long>(count_elements(target.parameters())), path.c_str());
  }
  root.reset();

  nlohmann::json meta = {
      {"source", "official SAGE release (github.com/Wenchao-M/SAGE)"},
      {"imported_from", std::filesystem::absolute(args.dir).lexically_normal().string()},
      {"preset", args.preset},
      {"half_precision", args.half},
      {"body", args.body.empty() ? "default (sage import-official --help)"
                                 : std::filesystem::absolute(args.body).lexically_normal().string()}};
  meta.update(body_meta(body));
  sage::io::save_model_file(args.output, sage::model::model_file_of(*model, meta.dump()), args.half);
  if (!quiet)
    std::printf("wrote %s: %lld parameters%s\n", args.output.c_str(),
                static_cast<long long>(count_elements(model->parameters())), args.half ? " (float16)" : "");
}

sage::cli::CommandRegistrar register_import_official(50, [](CLI::App& app) {
  auto args = std::make_shared<ImportArgs>();
  auto* cmd = app.add_subcommand(
      "import-official",
      "Convert the released SAGE checkpoints (DIR/{upper_vqvae,lower_vqvae,decoder,refiner}/best.pth.tar) "
      "into a model file");
  sage::cli::add_option(cmd, "-i,--input", args->dir, "Folder of the released checkpoints", {"dir"})
      ->required()
      ->check(CLI::ExistingDirectory);
  cmd->add_option("-o,--output", args->output, "Model file to write (.sage)")->required();
  cmd->add_option("--preset", args->preset, "Model preset (name or JSON file) the checkpoints must match")
      ->capture_default_str();
  cmd->add_option("--body", args->body,
                  "The body to place motion on (npz: a prepared sequence, an exported motion or an SMPL "
                  "body model); default: the project's mean training skeleton in SMPL's rest pose "
                  "(README: Using the released weights)")
      ->check(CLI::ExistingFile);
  sage::cli::add_precision_option(cmd, args->half, "--half");
  cmd->callback([args] { run(*args); });
});

}  // namespace
