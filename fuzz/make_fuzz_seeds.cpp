// Seeds no text editor makes: a complete model file of a tiny configuration (every weight the
// engine reads, small random values), so the model-file fuzzer starts past the archive and the
// configuration, where the networks are built; and torch.save archives whose pickles nest past
// the unpickler's depth bound (tuples, and lists appended into lists), so the checkpoint fuzzer
// starts at that bound.
//   make_fuzz_seeds DIR   writes DIR/model_file/tiny.sage and DIR/checkpoint/deep_*.pt
#include <cstdio>
#include <filesystem>
#include <random>

#include "engine/config.h"
#include "engine/model.h"
#include "format/zip.h"
#include "io/model_file.h"
#include "io/torch_checkpoint.h"
#include "sage/error.h"

namespace {

constexpr const char* kTinyConfig = R"({
  "name": "fuzz-tiny",
  "model": {
    "window": 8,
    "vqvae": {"width": 8, "heads": 2, "encoder_layers": 1, "decoder_layers": 1,
              "latent_dim": 8, "codebooks": 2, "codebook_size": 4, "max_length": 16},
    "diffusion": {"width": 8, "heads": 2, "upper_layers": 1, "lower_layers": 1,
                  "timestep_frequencies": 8, "train_steps": 20, "inference_steps": 2},
    "decoder": {"width": 8, "heads": 2, "layers": 1, "condition_dim": 8, "max_length": 16},
    "refiner": {"hidden": 8, "layers": 1}
  }
})";

// Writes DIR/<name>: a torch.save archive of `pickle`, which the unpickler must refuse.
void write_checkpoint_seed(const std::filesystem::path& dir, const std::string& name,
                           const std::string& pickle) {
  sage::format::ZipWriter zip;
  zip.add("archive/data.pkl", pickle);
  zip.add("archive/version", "3\n");
  const std::string path = (dir / name).string();
  zip.write(path);
  try {
    sage::io::load_torch_checkpoint(path);
  } catch (const sage::Error&) {
    return;
  }
  sage::fail(path, "loads, but its pickle nests past the bound");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: make_fuzz_seeds DIR\n");
    return 2;
  }
  try {
    const sage::engine::ModelConfig config = sage::engine::parse_model_config(kTinyConfig, "tiny");
    sage::io::ModelFile file;
    file.config_json = kTinyConfig;
    file.meta_json = R"({"source": "make_fuzz_seeds"})";
    std::mt19937 rng(1);
    std::normal_distribution<float> normal(0.0f, 0.1f);
    for (const auto& [name, shape] : sage::engine::expected_weights(config)) {
      at::Tensor values = at::empty(shape, at::kFloat);
      float* v = values.data_ptr<float>();
      for (int64_t i = 0; i < values.numel(); ++i) v[i] = normal(rng);
      file.tensors.emplace_back(name, values);
    }
    const std::filesystem::path seeds(argv[1]);
    std::filesystem::create_directories(seeds / "model_file");
    std::filesystem::create_directories(seeds / "checkpoint");
    const size_t deep = 2000;  // twice the bound, small enough for the fuzzer's length limit
    write_checkpoint_seed(seeds / "checkpoint", "deep_tuples.pt",
                          "\x80\x02]" + std::string(deep, '\x85') + ".");  // ((([],),),)...
    write_checkpoint_seed(
        seeds / "checkpoint", "deep_lists.pt",
        "\x80\x02" + std::string(deep, ']') + std::string(deep - 1, 'a') + ".");  // [[[...]]]
    const std::string path = (seeds / "model_file" / "tiny.sage").string();
    sage::io::save_model_file(path, file, /*half_precision=*/true);
    sage::engine::Model::load(path, "generic");  // the seed itself must load
    std::printf("%s: %zu weights, %ju bytes\n", path.c_str(), file.tensors.size(),
                std::uintmax_t(std::filesystem::file_size(path)));
  } catch (const sage::Error& e) {
    std::fprintf(stderr, "make_fuzz_seeds: %s\n", e.what());
    return 1;
  }
  return 0;
}
