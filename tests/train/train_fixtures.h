#pragma once
// Tiny synthetic training data (prepared sequences with a manifest) and a tiny preset, so that
// every stage trains in a fraction of a second.
#include <ATen/ATen.h>

#include <filesystem>
#include <fstream>
#include <string>

#include <nlohmann/json.hpp>

#include "../eval/eval_fixtures.h"
#include "data/sequence.h"
#include "geometry/rotation.h"

namespace sage::test {

// `train` + `validation` sequences of smooth motion on bodies of different sizes (each its own
// skeleton), written as DIR/seq_<i>.npz with DIR/manifest.json.
inline void write_training_data(const std::string& dir, int train = 4, int validation = 2,
                                int64_t frames = 48) {
  std::filesystem::create_directories(dir);
  nlohmann::json sequences = nlohmann::json::array();
  for (int i = 0; i < train + validation; ++i) {
    auto skeleton = geo::smpl::skeleton_from_rest_joints(smpl_like_rest_joints() * (0.9 + 0.05 * i));
    auto aa = smooth_axis_angles(frames + 1, 0.4, 10 + i);
    auto trans = at::zeros({frames + 1, 3}, at::kDouble);
    trans.select(1, 0).copy_(at::arange(frames + 1, at::kDouble) * 0.01 * (i + 1));
    auto seq = data::build_sequence(geo::axis_angle_to_matrix(aa), trans, skeleton, 60.0, true);
    seq.source = "synthetic " + std::to_string(i);
    const std::string name = "seq_" + std::to_string(i) + ".npz";
    data::write_sequence((std::filesystem::path(dir) / name).string(), seq);
    sequences.push_back(
        {{"path", name}, {"split", i < train ? "train" : "validation"}, {"frames", seq.num_frames()}});
  }
  std::ofstream(std::filesystem::path(dir) / "manifest.json")
      << nlohmann::json{{"sequences", sequences}}.dump(1);
}

// A tiny model (window 8) and short schedules: 4 steps per epoch on write_training_data().
inline nlohmann::json tiny_preset() {
  return nlohmann::json::parse(R"({
    "name": "tiny",
    "model": {
      "window": 8,
      "vqvae": {"width": 16, "heads": 2, "encoder_layers": 1, "decoder_layers": 1,
                "latent_dim": 16, "codebooks": 2, "codebook_size": 8, "max_length": 32},
      "diffusion": {"width": 16, "heads": 2, "upper_layers": 1, "lower_layers": 1,
                    "timestep_frequencies": 16, "train_steps": 100, "inference_steps": 2},
      "decoder": {"width": 16, "heads": 2, "layers": 1, "condition_dim": 16, "max_length": 32},
      "refiner": {"hidden": 16, "layers": 1}
    },
    "train": {
      "seed": 7,
      "vqvae": {"epochs": 3, "batch_size": 16, "windows_per_sequence": 16, "lr": 3e-3},
      "diffusion_upper": {"epochs": 3, "batch_size": 16, "windows_per_sequence": 16, "lr": 3e-3},
      "diffusion_lower": {"epochs": 3, "batch_size": 16, "windows_per_sequence": 16, "lr": 3e-3},
      "decoder": {"epochs": 3, "decoder_only_epochs": 2, "batch_size": 16,
                  "windows_per_sequence": 16, "lr": 3e-3, "finetune_lr": 1e-3},
      "refiner": {"epochs": 3, "crop_frames": 24, "crops_per_sequence": 4, "batch_size": 2,
                  "lr": 3e-3, "milestones": [2]},
      "validation": {"windows": 32, "sequences": 2, "batch_size": 16}
    }
  })");
}

inline std::string write_tiny_preset(const std::string& dir) {
  const std::string path = (std::filesystem::path(dir) / "tiny.json").string();
  std::ofstream(path) << tiny_preset().dump(1);
  return path;
}

}  // namespace sage::test
