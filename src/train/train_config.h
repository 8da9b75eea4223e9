#pragma once
// Every training hyper-parameter (SAGE.md sections 3-6), read from a preset's "train" object.
// Defaults are the released values; a preset's "train" overrides them key by key, and
// command-line `--set stage.key=value` overrides the preset (the key must exist and keep its
// type). Unknown keys fail, naming the key, so a typo never trains with a silent default.
#include <nlohmann/json.hpp>

#include <cstdint>
#include <regex>
#include <string>
#include <vector>

namespace sage::train {

// AdamW with a MultiStepLR schedule: lr * gamma^(number of milestones <= epoch).
struct OptimizerConfig {
  double lr = 1e-4;
  std::vector<double> betas{0.9, 0.999};
  double weight_decay = 1e-4;
  std::vector<int64_t> milestones;
  double gamma = 1.0;

  double lr_at(int64_t epoch) const;
};

// Both part VQ-VAEs (section 3).
struct VqvaeTrainConfig {
  int64_t epochs = 40;
  int64_t batch_size = 512;
  int64_t windows_per_sequence = 500;  // random windows per sequence per epoch ("dataset repeat")
  OptimizerConfig optimizer{1e-4, {0.9, 0.99}, 1e-4, {30, 50}, 0.25};
  double mask_probability = 0.5;  // per non-root part joint, for the whole window
  double mask_value = 0.01;
  double root_weight = 0.2;  // recon: root x root_weight + other joints
  double vq_weight = 0.25;   // commitment + contrastive
  double fk_weight = 5.0;
  double hand_weight = 5.0;  // upper part only
};

// One latent diffusion model (section 4).
struct DiffusionTrainConfig {
  int64_t epochs = 51;
  int64_t batch_size = 400;
  int64_t windows_per_sequence = 500;
  OptimizerConfig optimizer{2e-4, {0.9, 0.999}, 1e-4, {20, 30}, 0.25};
};

// Full-body decoder (section 5): `decoder_only_epochs` on latents of the frozen reverse
// processes, then decoder and both diffusion models together at `finetune_lr` (fresh AdamW).
struct DecoderTrainConfig {
  int64_t epochs = 12;
  int64_t decoder_only_epochs = 6;
  // The first this many decoder-only epochs read the frozen VQ-VAEs' latents of the true motion
  // (zq, the diffusion models' targets) instead of sampling the reverse processes: no sampling,
  // so a step costs a fraction, and the decoder learns the latent space before it meets the
  // diffusion models' errors in the epochs after. 0 in the released recipe.
  int64_t encoded_latent_epochs = 0;
  int64_t batch_size = 300;
  int64_t windows_per_sequence = 500;
  OptimizerConfig optimizer{1e-4, {0.9, 0.999}, 1e-4, {}, 1.0};
  double finetune_lr = 8e-5;
  double root_weight = 0.02;     // mean ||root 6D error||
  double joint_weight = 1.0;     // mean ||6D error|| of the other joints
  double position_weight = 5.0;  // mean ||position error|| after head alignment
  double hand_weight = 0.0;      // the same for the hands alone (not in the released recipe)
};

// Refiner (section 6): random crops of the frozen pipeline's per-frame outputs.
struct RefinerTrainConfig {
  int64_t epochs = 18;
  int64_t crop_frames = 500;
  int64_t crops_per_sequence = 1;  // crops per sequence per epoch
  int64_t batch_size = 1;          // crops per step
  // Training sequences whose frozen-pipeline outputs are computed (a random subset; 0: all).
  int64_t sequences = 0;
  OptimizerConfig optimizer{8e-5, {0.9, 0.999}, 1e-4, {15}, 0.2};
  double recon_weight = 0.01;
  double velocity_weight = 60.0;         // 1-frame differences
  double stride_velocity_weight = 20.0;  // differences at `velocity_stride` frames
  int64_t velocity_stride = 3;
  double fk_weight = 0.01;
  double hand_weight = 0.01;
  double jitter_weight = 0.03;
  // Standard deviation of Gaussian noise added to each input value (6D) in training, new every
  // step; 0 in the released recipe. The pipeline's outputs on its own training sequences are
  // nearly as smooth as the motion, so without it the refiner never sees the frame-to-frame
  // noise it must remove on motion the model has not learnt.
  double input_noise = 0.0;
  // The frozen pipeline makes the refiner's training inputs with the decoder's dropout on (its
  // validation inputs never): frame-to-frame errors of the network's own kind, where the
  // pipeline on its own training sequences makes almost none. False in the released recipe.
  bool input_dropout = false;
};

// Per-epoch validation: the loss on fixed windows of the validation split (drawn once from
// `seed`); for the decoder and refiner also the evaluation metrics, and for the refiner its loss
// over whole sequences, on `sequences` validation sequences (a fixed random subset; 0: all).
struct ValidationConfig {
  int64_t windows = 2048;
  int64_t sequences = 0;
  int64_t batch_size = 1024;  // windows per forward pass
  uint64_t seed = 20240617;
};

// Copies of the training sequences (data/augment.h) appended to the training split for every
// stage; none in the released recipe. All are made from the recorded sequences alone (a mirrored
// copy is not also reversed, sped up or bent), in this order after them: mirrored, reversed,
// speed and bent copies.
//
// Motion copies: with `mirror`, one mirror image of each sequence (left and right swapped); with
// `reverse_locomotion`, one time-reversed copy of each sequence whose manifest path matches
// `reverse_pattern` (an ECMAScript regular expression, case-insensitive, found anywhere in the
// path; time reversal keeps only locomotion plausible: a walk backwards is still a walk, a sit
// down reversed is a stand up with the wrong dynamics); `speed_copies` copies of each played
// faster or slower, each by a factor drawn log-uniformly from `speed_range` (so [0.8, 1.25] is as
// likely slower as faster) from the run's seed and the sequence's index and copy, of the
// sequences whose path matches `speed_pattern` (as reverse_pattern; empty: every sequence), each
// also mirrored with `mirror` (so that a rare motion's copies come in both directions). A speed
// copy with fewer frames than a training window is left out.
//
// Bent copies: each draws its bends, head share and crouch uniformly from the [min, max] ranges,
// from the run's seed and the sequence's index; a copy whose crouch is above 0 is crouched
// (data::crouch) after it is bent.
struct AugmentConfig {
  bool mirror = false;                         // one mirrored copy per training sequence
  bool reverse_locomotion = false;             // one reversed copy per sequence matching the pattern
  std::string reverse_pattern = "walk|run";    // which manifest paths are locomotion
  int64_t speed_copies = 0;                    // per training sequence (matching speed_pattern)
  std::string speed_pattern;                   // which manifest paths get speed copies ("": all)
  std::vector<double> speed_range{0.8, 1.25};  // [min, max] factor, within [0.5, 2]
  int64_t bent_copies = 0;                     // per training sequence
  std::vector<double> spine_degrees{-5, 15};   // forward bend of spine1-3 together
  std::vector<double> neck_degrees{0, 30};     // forward bend of the neck
  std::vector<double> head_share{0, 1};        // share of the whole bend the head turns back
  std::vector<double> crouch_metres{0, 0};     // how far the body sinks on bent knees, after the bend

  // reverse_pattern and speed_pattern compiled as described; fail naming `where` and the key
  // when not a regular expression.
  std::regex locomotion_regex(const std::string& where) const;
  std::regex speed_regex(const std::string& where) const;
};

struct TrainConfig {
  uint64_t seed = 0;
  // "bf16": the networks being trained run their forward passes under CPU autocast to
  // bfloat16 (weights, optimizer state, losses and validation stay float32), and frozen
  // networks sample on the fast bf16 inference path; "fp32": float32 throughout. bf16 applies
  // on CPUs with AVX512-BF16 only; elsewhere the run trains in float32 and says so.
  std::string precision = "bf16";
  VqvaeTrainConfig vqvae;
  DiffusionTrainConfig diffusion_upper;
  DiffusionTrainConfig diffusion_lower{41, 512, 500, {2e-4, {0.9, 0.999}, 1e-4, {15, 20}, 0.2}};
  DecoderTrainConfig decoder;
  RefinerTrainConfig refiner;
  ValidationConfig validation;
  AugmentConfig augment;

  // Fails (naming `where` and the key) on values no training can use.
  void validate(const std::string& where) const;
};

nlohmann::json train_config_to_json(const TrainConfig& config);
// `train` over the defaults; unknown keys or mistyped values fail naming `where` and the key.
TrainConfig train_config_from_json(const nlohmann::json& train, const std::string& where);
// Applies "a.b=value" assignments to a "train" object (value parsed as JSON, else a string).
nlohmann::json apply_overrides(const nlohmann::json& train, const std::vector<std::string>& sets);

}  // namespace sage::train
