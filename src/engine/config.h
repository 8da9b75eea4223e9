#pragma once
// The model configuration: every architecture size of the SAGE networks (SAGE.md sections 3-7).
// Defaults are the released configuration (preset `sage`). Presets are JSON documents
//   {"name": ..., "description": ..., "model": {...}, "train": {...}}
// of which this file reads "model" only ("train" belongs to the training code).
#include <nlohmann/json.hpp>

#include <cstdint>
#include <string>
#include <vector>

#include "engine/smpl.h"

namespace sage::engine {

// Both part VQ-VAEs (section 3).
struct VqvaeConfig {
  int64_t width = 256;  // transformer width (emb, stacks, post_quant_emb)
  int64_t heads = 4;
  int64_t encoder_layers = 4;
  int64_t decoder_layers = 4;
  int64_t mlp_ratio = 4;              // block MLP hidden = mlp_ratio * width
  int64_t latent_dim = 384;           // z / zq width, also the diffusion latent width
  int64_t codebooks = 8;              // latent_dim splits into `codebooks` chunks
  int64_t codebook_size = 64;         // entries per codebook
  double beta = 1.0;                  // commitment weight
  double encoder_dropout = 0.0;       // encoder stack input (released config `dropout`)
  double decoder_dropout = 0.1;       // decoder stack input (released default)
  double block_dropout = 0.1;         // attention weights, attention output, MLP output
  int64_t max_length = 2048;          // rows of the frozen sine table
  double usage_decay = 0.99;          // EMA of codebook usage (`embed_prob`)
  int64_t contrastive_codebooks = 2;  // the contrastive term uses codebooks [0, n)
  double contrastive_temperature = 0.07;
};

// Both latent diffusion models and the DDIM scheduler (section 4).
struct DiffusionConfig {
  int64_t width = 512;
  int64_t heads = 8;
  int64_t upper_layers = 12;
  int64_t lower_layers = 12;
  int64_t mlp_ratio = 4;
  int64_t timestep_frequencies = 256;  // sinusoidal timestep embedding size
  int64_t condition_rows = 22;         // cond_encoder output rows (x 18 features)
  int64_t condition_mask_rows = 2;     // training: rows per sample set to condition_mask_value
  double condition_mask_value = 0.01;
  int64_t train_steps = 1000;
  std::string beta_schedule = "squaredcos_cap_v2";  // or "linear", "scaled_linear"
  double beta_start = 0.00085;                      // used by the linear schedules only
  double beta_end = 0.012;
  int64_t inference_steps = 5;
  double eta = 0.0;
  double init_noise_sigma = 0.01;
};

// What sampling may ask: every DDIM step runs both latent diffusion networks once more over every
// window, and the paper samples with 5 (1000 steps made 60 frames take 90 s). The noise is the
// paper's 0.01 at most a thousand times over; beyond, outputs lose precision, then turn NaN.
inline constexpr int64_t kMaxInferenceSteps = 50;
inline constexpr double kMaxInitNoiseSigma = 10.0;

// Full-body decoder (section 5).
struct DecoderConfig {
  int64_t width = 256;
  int64_t heads = 4;
  int64_t layers = 4;
  int64_t mlp_ratio = 4;
  int64_t condition_dim = 384;  // cond_encoder2 output
  int64_t condition_rows = 22;
  double input_dropout = 0.1;
  double block_dropout = 0.1;
  int64_t max_length = 2048;
};

// Refiner (section 6).
struct RefinerConfig {
  int64_t hidden = 512;
  int64_t layers = 2;
  // Whether inference runs the refiner unless told otherwise: false where training found it
  // made the motion worse (models/README.md says why for the shipped model).
  bool on_by_default = true;
};

// Output smoothing (engine/smoothing.h), after the refiner and before IK.
struct SmoothingConfig {
  // New-frame weight per joint in (0, 1] (1: as predicted), `joints` of them; empty: off (the
  // released pipeline). Per 60 fps frame.
  std::vector<double> joint_weights;
};

struct ModelConfig {
  std::string name = "sage";
  std::string description;
  int64_t window = 20;  // N, even
  int64_t joints = 22;
  std::vector<int64_t> sparse_joints{smpl::kObserved.begin(), smpl::kObserved.end()};
  int64_t sparse_features = 18;  // per observed joint: rot 6, drot 6, p 3, dp 3
  std::vector<int64_t> upper_joints{smpl::kUpperPart.begin(), smpl::kUpperPart.end()};
  std::vector<int64_t> lower_joints{smpl::kLowerPart.begin(), smpl::kLowerPart.end()};
  VqvaeConfig vqvae;
  DiffusionConfig diffusion;
  DecoderConfig decoder;
  RefinerConfig refiner;
  SmoothingConfig smoothing;

  int64_t motion_dim() const { return joints * 6; }                                       // 132
  int64_t latent_length() const { return window / 2; }                                    // 10
  int64_t sparse_dim() const { return int64_t(sparse_joints.size()) * sparse_features; }  // 54

  // Fails (sage::Error naming `where` and the field) on inconsistent sizes.
  void validate(const std::string& where) const;
  // Samples `steps` DDIM steps instead of the configured ones when steps > 0 (0 keeps them),
  // validated naming `where` (the option that asked for them).
  void override_inference_steps(int64_t steps, const std::string& where);
};

// The "model" object of a preset (missing fields keep their defaults, unknown ones fail).
nlohmann::json model_config_to_json(const ModelConfig& config);
ModelConfig model_config_from_json(const nlohmann::json& model, const std::string& where);

// Parses a configuration text: a whole preset document (its "model" object is read, "name"
// and "description" too) or a bare "model" object.
ModelConfig parse_model_config(const std::string& json_text, const std::string& where);
// The whole preset document with `config` as its "model" object.
std::string model_config_document(const ModelConfig& config);

// Resolves a preset: an existing file path as is, otherwise `<name>.json` in
// $SAGE_CONFIG_DIR, <executable>/../share/sage/configs, then the source tree's configs/.
std::string find_preset(const std::string& name_or_path);
// The whole preset document (with "train" when present).
nlohmann::json load_preset_document(const std::string& name_or_path);
ModelConfig load_model_config(const std::string& name_or_path);

}  // namespace sage::engine
