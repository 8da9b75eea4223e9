#include "train/dataset.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <regex>

#include "core/files.h"
#include "data/augment.h"
#include "data/features.h"
#include "data/sequence.h"
#include "model/batch_shard.h"
#include "sage/error.h"

namespace sage::train {

namespace fs = std::filesystem;
using json = nlohmann::json;

std::vector<ManifestEntry> read_manifest(const std::string& data_dir) {
  const std::string path = (fs::path(data_dir) / "manifest.json").string();
  require_regular_file(path);
  json doc;
  try {
    doc = json::parse(read_file(path));
  } catch (const json::exception& e) {
    fail(path, std::string("invalid JSON: ") + e.what());
  }
  if (!doc.is_object() || !doc.contains("sequences") || !doc["sequences"].is_array())
    fail(path, "expected an object with a \"sequences\" array (a `sage prepare` manifest)");
  std::vector<ManifestEntry> entries;
  const json& sequences = doc["sequences"];
  for (size_t i = 0; i < sequences.size(); ++i) {
    const json& s = sequences[i];
    const std::string where = path + "[sequences][" + std::to_string(i) + "]";
    if (!s.is_object() || !s.contains("path") || !s["path"].is_string() || !s.contains("split") ||
        !s["split"].is_string())
      fail(where, "expected an object with string \"path\" and \"split\"");
    ManifestEntry e;
    e.path = s["path"].get<std::string>();
    e.split = s["split"].get<std::string>();
    if (s.contains("frames") && s["frames"].is_number_integer()) e.frames = s["frames"].get<int64_t>();
    entries.push_back(std::move(e));
  }
  return entries;
}

MotionSet load_motion_set(const std::string& data_dir, const std::string& split, int64_t min_frames,
                          int64_t max_sequences, const torch::Device& device, const AugmentConfig& augment,
                          uint64_t seed) {
  MotionSet set;
  std::vector<torch::Tensor> rotations, sparse, offsets;
  int64_t rows = 0;
  auto add = [&](const std::string& name, const data::PreparedSequence& seq) {
    set.paths.push_back(name);
    set.first_row.push_back(rows);
    set.frames.push_back(seq.num_frames());
    rows += seq.num_frames();
    rotations.push_back(seq.rotation_local.to(torch::kFloat));
    sparse.push_back(data::sparse_to_joint_major(seq.sparse.to(torch::kFloat)));
    offsets.push_back(seq.skeleton.offsets.to(torch::kFloat));
  };
  // The recorded sequences, kept while their copies are made.
  std::vector<data::PreparedSequence> recorded;
  const bool copies =
      augment.mirror || augment.reverse_locomotion || augment.speed_copies > 0 || augment.bent_copies > 0;
  for (const auto& entry : read_manifest(data_dir)) {
    if (entry.split != split) continue;
    if (max_sequences > 0 && set.size() >= max_sequences) break;
    const std::string path = (fs::path(data_dir) / entry.path).string();
    data::PreparedSequence seq = data::read_sequence(path);
    if (seq.num_frames() < min_frames) {
      ++set.skipped_short;
      continue;
    }
    if (set.parents.empty()) set.parents = seq.skeleton.parents;
    if (seq.skeleton.parents != set.parents)
      fail(path, "skeleton_parents differ from those of " + set.paths.front() +
                     " (training expects one kinematic tree)");
    add(entry.path, seq);
    if (copies) recorded.push_back(std::move(seq));
  }
  const size_t count = recorded.size();
  auto add_copy = [&](const std::string& name, const data::PreparedSequence& copy, int64_t& counter) {
    if (copy.num_frames() < min_frames) {
      ++set.skipped_short;
      return;
    }
    add(name, copy);
    ++counter;
  };
  if (augment.mirror)
    for (size_t i = 0; i < count; ++i)
      add_copy(set.paths[i] + "#mirrored", data::mirror(recorded[i]), set.mirrored_copies);
  if (augment.reverse_locomotion) {
    const std::regex locomotion = augment.locomotion_regex("load_motion_set");
    for (size_t i = 0; i < count; ++i)
      if (std::regex_search(set.paths[i], locomotion))
        add_copy(set.paths[i] + "#reversed", data::reverse_time(recorded[i]), set.reversed_copies);
  }
  const std::regex speed_paths = augment.speed_regex("load_motion_set");
  for (size_t i = 0; i < count; ++i) {
    if (!augment.speed_pattern.empty() && !std::regex_search(set.paths[i], speed_paths)) continue;
    for (int64_t k = 0; k < augment.speed_copies; ++k) {
      // Its own stream (the last word), apart from the bent copies' generators.
      std::seed_seq words{uint32_t(seed), uint32_t(seed >> 32), uint32_t(i), uint32_t(k), 0x5eedu};
      std::mt19937_64 rng(words);
      // Log-uniform, so a factor and its reciprocal are equally likely; clamped against rounding
      // out of the range (validated by the config).
      const std::vector<double>& range = augment.speed_range;
      std::uniform_real_distribution<double> log_factor(std::log(range[0]), std::log(range[1]));
      const double factor = std::clamp(std::exp(log_factor(rng)), range[0], range[1]);
      const data::PreparedSequence copy = data::change_speed(recorded[i], factor);
      add_copy(set.paths[i] + "#speed" + std::to_string(k), copy, set.speed_copies);
      if (augment.mirror)
        add_copy(set.paths[i] + "#speed" + std::to_string(k) + "#mirrored", data::mirror(copy),
                 set.speed_copies);
    }
  }
  for (size_t i = 0; i < count; ++i) {
    for (int64_t k = 0; k < augment.bent_copies; ++k) {
      std::mt19937_64 rng(seed * 1000003ULL + i * 131ULL + uint64_t(k));
      std::uniform_real_distribution<double> unit(0.0, 1.0);
      auto draw = [&](const std::vector<double>& range) {  // [min, max], validated by the config
        return range[0] + (range[1] - range[0]) * unit(rng);
      };
      data::SpineBend bend;
      bend.spine_degrees = draw(augment.spine_degrees);
      bend.neck_degrees = draw(augment.neck_degrees);
      bend.head_share = draw(augment.head_share);
      const double crouch = draw(augment.crouch_metres);
      data::PreparedSequence copy = data::bend_spine(recorded[i], bend);
      add(set.paths[i] + "#bent" + std::to_string(k), crouch > 0 ? data::crouch(copy, crouch) : copy);
      ++set.bent_copies;
    }
  }
  if (set.size() == 0) return set;
  set.rotations = torch::cat(rotations, 0).to(device);
  set.sparse = torch::cat(sparse, 0).to(device);
  set.offsets = torch::stack(offsets, 0).to(device);
  return set;
}

MotionSet select_sequences(const MotionSet& set, const std::vector<int64_t>& indices) {
  MotionSet out;
  out.parents = set.parents;
  std::vector<torch::Tensor> rotations, sparse;
  int64_t rows = 0;
  for (int64_t i : indices) {
    out.paths.push_back(set.paths[size_t(i)]);
    out.first_row.push_back(rows);
    out.frames.push_back(set.frames[size_t(i)]);
    rows += set.frames[size_t(i)];
    rotations.push_back(set.rows_of(set.rotations, i));
    sparse.push_back(set.rows_of(set.sparse, i));
  }
  if (indices.empty()) return out;
  out.rotations = torch::cat(rotations, 0);
  out.sparse = torch::cat(sparse, 0);
  out.offsets = set.offsets.index_select(
      0, torch::tensor(indices, torch::TensorOptions().dtype(torch::kLong)).to(set.offsets.device()));
  return out;
}

std::vector<int64_t> random_subset(const MotionSet& set, int64_t count, uint64_t seed) {
  std::vector<int64_t> all(static_cast<size_t>(set.size()));
  for (int64_t i = 0; i < set.size(); ++i) all[size_t(i)] = i;
  if (count <= 0 || count >= set.size()) return all;
  std::mt19937_64 rng(seed);
  std::shuffle(all.begin(), all.end(), rng);
  all.resize(size_t(count));
  std::sort(all.begin(), all.end());
  return all;
}

std::vector<Crop> draw_crops(const MotionSet& set, int64_t length, int64_t per_sequence,
                             std::mt19937_64& rng) {
  std::vector<Crop> crops;
  crops.reserve(size_t(set.size() * per_sequence));
  for (int64_t s = 0; s < set.size(); ++s) {
    const int64_t frames = set.frames[s], used = std::min(length, frames);
    std::uniform_int_distribution<int64_t> start(0, frames - used);
    for (int64_t r = 0; r < per_sequence; ++r) crops.push_back({s, start(rng), used});
  }
  std::shuffle(crops.begin(), crops.end(), rng);
  return crops;
}

torch::Tensor gather(const MotionSet& set, const torch::Tensor& aligned, const std::vector<Crop>& crops,
                     int64_t begin, int64_t count) {
  const int64_t length = crops[size_t(begin)].length;
  std::vector<int64_t> first(static_cast<size_t>(count));
  for (int64_t i = 0; i < count; ++i) {
    const Crop& c = crops[size_t(begin + i)];
    TORCH_CHECK(c.length == length, "gather: crops of one batch must share a length");
    first[size_t(i)] = set.first_row[size_t(c.sequence)] + c.start;
  }
  auto long_options = torch::TensorOptions().dtype(torch::kLong);
  torch::Tensor rows =
      (torch::tensor(first, long_options).unsqueeze(1) + torch::arange(length, long_options).unsqueeze(0))
          .reshape({-1})
          .to(aligned.device());
  std::vector<int64_t> shape{count, length};
  shape.insert(shape.end(), aligned.sizes().begin() + 1, aligned.sizes().end());
  return aligned.index_select(0, rows).view(shape);
}

torch::Tensor gather_offsets(const MotionSet& set, const std::vector<Crop>& crops, int64_t begin,
                             int64_t count) {
  std::vector<int64_t> sequences(static_cast<size_t>(count));
  for (int64_t i = 0; i < count; ++i) sequences[size_t(i)] = crops[size_t(begin + i)].sequence;
  torch::Tensor index =
      torch::tensor(sequences, torch::TensorOptions().dtype(torch::kLong)).to(set.offsets.device());
  return set.offsets.index_select(0, index);
}

torch::Tensor mask_part_joints(const torch::Tensor& part_rotations, int64_t keep_slot, double probability,
                               double value, c10::optional<at::Generator> generator) {
  const int64_t B = part_rotations.size(0), P = part_rotations.size(2);
  torch::Tensor draw = model::draw_batch_rows({B, P}, [&](at::IntArrayRef whole) {
    return generator ? at::rand(whole, generator, torch::TensorOptions().device(generator->device()))
                     : torch::rand(whole, part_rotations.options());
  });
  torch::Tensor masked = (draw < probability).to(part_rotations.device());
  if (keep_slot >= 0) masked.select(1, keep_slot).fill_(false);
  return torch::where(masked.view({B, 1, P, 1}), torch::full({}, value, part_rotations.options()),
                      part_rotations);
}

}  // namespace sage::train
