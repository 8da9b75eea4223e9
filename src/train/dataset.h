#pragma once
// Training data: the prepared sequences of one split (data/sequence.h, listed by
// DIR/manifest.json) held whole in memory as a few concatenated tensors on the training device,
// so that a batch of random windows is one index_select per tensor.
#include <torch/torch.h>

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "train/train_config.h"

namespace sage::train {

struct ManifestEntry {
  std::string path;   // relative to the data folder
  std::string split;  // "train", "validation", "test"
  int64_t frames = 0;
};

// DIR/manifest.json as `sage prepare` writes it; fails naming the file and the entry.
std::vector<ManifestEntry> read_manifest(const std::string& data_dir);

struct MotionSet {
  std::vector<std::string> paths;  // per sequence, relative to the data folder
  std::vector<int64_t> first_row;  // row of each sequence's first frame
  std::vector<int64_t> frames;     // frames per sequence
  torch::Tensor rotations;         // (rows, J*6) 6D local rotations
  torch::Tensor sparse;            // (rows, S, 18) joint-major sparse input
  torch::Tensor offsets;           // (sequences, J, 3) each sequence's body
  std::vector<int> parents;        // the kinematic tree (the same for every sequence)
  int64_t skipped_short = 0;       // sequences (or speed copies) left out as shorter than asked
  // Copies made by train.augment, after the recorded sequences in this order (so the recorded
  // ones are the first size() - copies()).
  int64_t mirrored_copies = 0, reversed_copies = 0, speed_copies = 0;
  int64_t bent_copies = 0;  // how many of the sequences (the last ones) are bent copies

  int64_t size() const { return int64_t(paths.size()); }
  int64_t copies() const { return mirrored_copies + reversed_copies + speed_copies + bent_copies; }
  int64_t rows() const { return rotations.defined() ? rotations.size(0) : 0; }
  // One sequence's rows of a (rows, ...) tensor aligned with this set.
  torch::Tensor rows_of(const torch::Tensor& aligned, int64_t sequence) const {
    return aligned.narrow(0, first_row[sequence], frames[sequence]);
  }
};

// Reads the sequences of `split` with at least `min_frames` frames (at most `max_sequences`
// of them, in manifest order, when > 0) onto `device`; empty when there are none. The copies
// `augment` asks for (train_config.h AugmentConfig, data/augment.h), each of a recorded sequence
// i read here, follow the recorded ones in this order: "<path>#mirrored" (augment.mirror),
// "<path>#reversed" (augment.reverse_locomotion, where the path matches reverse_pattern),
// "<path>#speed<k>" (k < augment.speed_copies; shorter than min_frames: left out and counted in
// skipped_short), "<path>#bent<k>" (k < augment.bent_copies). Speed copy k and bent copy k of
// sequence i draw from generators seeded by (seed, i, k), so a set is the same whatever else is
// read.
MotionSet load_motion_set(const std::string& data_dir, const std::string& split, int64_t min_frames,
                          int64_t max_sequences, const torch::Device& device,
                          const AugmentConfig& augment = {}, uint64_t seed = 0);

// The sequences `indices` of a set (a copy).
MotionSet select_sequences(const MotionSet& set, const std::vector<int64_t>& indices);
// `count` of the set's sequences drawn at random from `seed` (all when count is 0 or more than
// there are), in set order.
std::vector<int64_t> random_subset(const MotionSet& set, int64_t count, uint64_t seed);

// A stretch of one sequence: `length` frames from `start`.
struct Crop {
  int64_t sequence = 0, start = 0, length = 0;
};

// `per_sequence` crops of every sequence, each `length` frames (the whole sequence when it is
// shorter) at a uniform random start, in a random order.
std::vector<Crop> draw_crops(const MotionSet& set, int64_t length, int64_t per_sequence,
                             std::mt19937_64& rng);

// Rows of crops [begin, begin + count) of a tensor aligned with the set, (count, length, ...);
// the crops must share one length.
torch::Tensor gather(const MotionSet& set, const torch::Tensor& aligned, const std::vector<Crop>& crops,
                     int64_t begin, int64_t count);
// Their bodies, (count, J, 3).
torch::Tensor gather_offsets(const MotionSet& set, const std::vector<Crop>& crops, int64_t begin,
                             int64_t count);

// VQ-VAE input masking (SAGE.md section 3): each joint of part rotations (B, N, P, 6) except
// slot `keep_slot` (the root; -1: none) is set to `value` for the whole window with
// probability `probability`. Draws from `generator` when given, else from torch's default one.
torch::Tensor mask_part_joints(const torch::Tensor& part_rotations, int64_t keep_slot, double probability,
                               double value, c10::optional<at::Generator> generator = c10::nullopt);

}  // namespace sage::train
