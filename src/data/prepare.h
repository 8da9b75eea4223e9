#pragma once
// `sage prepare`: motion capture files to canonical sequences (data/sequence.h), one .npz per
// input mirroring its relative path, plus DIR/manifest.json listing sequences, splits and totals.
// Files run on a small thread pool (one torch intra-op thread per worker); a bad file is skipped
// with its reason while the rest are written; an output newer than its input and made with the
// same options is kept as is.
#include <cstdint>
#include <string>
#include <vector>

namespace sage::data {

// Deterministic train / validation / test assignment.
struct SplitOptions {
  double val_fraction = 0.1;
  double test_fraction = 0.1;
  uint64_t seed = 0;
  // Files whose first capture group (or whole match) is equal land in the same split.
  std::string group_regex;
  // Named splits by regex, before the fractions: a file matching rules[k].second goes to split
  // rules[k].first (the first matching rule wins), e.g. {"validation", "_elderly_"} for one whole
  // style or {"content", "raise-up-"} for whole motion kinds.
  std::vector<std::pair<std::string, std::string>> rules;
};

// One split name ("train", "validation", "test") per key (relative path). Groups are ordered by
// a hash of (seed, group); the first round(n * test_fraction) are test, the next
// round(n * val_fraction) validation (at least one each when the fraction is positive and
// there are groups to spare).
std::vector<std::string> assign_splits(const std::vector<std::string>& keys, const SplitOptions& options);

struct PrepareCommon {
  std::string out_dir;
  SplitOptions split;
  std::string manifest_name = "manifest.json";
  int threads = 0;  // 0: all cores
  bool force = false;
  bool quiet = false;
};

struct AmassOptions {
  std::string body_model;  // SMPL-H male model.npz
  std::string root;        // AMASS folder
  std::string splits_dir;  // protocol 1 list files (<Dataset>_train.txt / _test.txt)
  int protocol = 0;        // 0: every motion file under root with PrepareCommon::split
};

struct BvhOptions {
  std::vector<std::string> inputs;  // files or folders (searched for .bvh / .bvh.gz)
  std::string map_path;             // JSON joint map; empty: detect the naming
  double scale = 0;                 // metres per unit; 0: detect
};

struct FileOutcome {
  std::string source;  // input path
  std::string output;  // relative to out_dir; empty when skipped before conversion
  std::string status;  // "written", "up to date", "skipped"
  std::string reason;  // why skipped
  std::string split;
  int64_t frames = 0;
  double fps = 0;
  double fk_error = 0;
  std::string units, resampling;  // BVH only
};

struct PrepareReport {
  std::vector<FileOutcome> files;  // sorted by output path, skipped files last
  int64_t sequences = 0, frames = 0, written = 0, up_to_date = 0, skipped = 0;
  int64_t excluded = 0;  // AMASS protocol 2: files of datasets the protocol does not use
  double max_fk_error = 0;
  std::string max_fk_error_file;
  double wall_seconds = 0;
  std::string manifest_path;  // empty when no sequence was written or up to date: none is written
  // Human-readable summary: counts, splits, units, worst FK errors, skipped files.
  std::string summary() const;
};

PrepareReport prepare_amass(const AmassOptions& options, const PrepareCommon& common);
PrepareReport prepare_bvh(const BvhOptions& options, const PrepareCommon& common);

}  // namespace sage::data
