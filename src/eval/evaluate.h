#pragma once
// Evaluation of a predictor over a folder of prepared sequences (data/sequence.h) by the
// protocol of SAGE.md section 7: the predictor maps each sequence's sparse input to 6D local
// rotations, the body is placed by the observed head, metrics are computed per sequence and
// averaged over sequences, overall, per source and (optionally) per group of names.
#include <ATen/ATen.h>

#include <functional>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>
#include <vector>

#include "data/sequence.h"
#include "engine/foot_lock.h"
#include "eval/metrics.h"

namespace sage::eval {

// sparse (T,54) float32 feature-major -> rotations (T,132) 6D local, any device.
using Predictor = std::function<at::Tensor(const at::Tensor& sparse)>;

// Converts a prediction to local rotation matrices (T,22,3,3) float64: (T,132) 6D or (T,66)
// axis-angle. Fails naming `where` on any other shape or a frame count other than `frames`.
at::Tensor prediction_to_rotations(const at::Tensor& prediction, int64_t frames, const std::string& where);

// A prediction file: (T,132) 6D or (T,66) axis-angle from a .npy, or the `poses` of an
// AMASS-style .npz (the first 66 values when it carries hand joints). Fails naming the file.
at::Tensor read_prediction(const std::string& path);

// Metrics of one prepared sequence against predicted local rotations (T,22,3,3): placed by the
// sequence's head_transform on its own skeleton, compared with joints_world and with the
// stored axis-angle (root_orient, pose_body).
Metrics evaluate_sequence(const data::PreparedSequence& sequence, const at::Tensor& predicted_rotations,
                          const std::string& where);

struct SequenceResult {
  std::string path;    // relative to the data folder
  std::string source;  // first folder of `path`, else the data folder's name
  std::string group;   // by EvalOptions::group_by; empty without grouping
  int64_t frames = 0;
  double predict_seconds = 0;
  Metrics metrics;
};

struct SourceSummary {
  std::string source;
  int64_t sequences = 0, frames = 0;
  Metrics mean;
};

struct EvalReport {
  std::string data_dir, split;
  std::vector<SequenceResult> sequences;
  Metrics mean;                          // over sequences
  std::vector<SourceSummary> by_source;  // sorted by source name
  std::string group_by;                  // the pattern, empty without grouping
  std::vector<SourceSummary> by_group;   // sorted by group name (`source` holds the group)
  std::vector<std::string> notes;        // split fallback, skipped sequences
  int64_t frames = 0;
  double predict_seconds = 0, wall_seconds = 0;
  nlohmann::ordered_json settings = nlohmann::ordered_json::object();  // the caller's (model...)
  double frames_per_second() const { return predict_seconds > 0 ? frames / predict_seconds : 0; }
};

struct EvalOptions {
  std::string split = "test";  // sequences of this manifest split; none there: all sequences
  bool progress = true;
  int64_t max_sequences = 0;  // 0: all (a quick look at a large set)
  // The tracked-point lock (geometry/ik.h) on each prediction before the metrics, towards the
  // sequence's own sparse input on its own skeleton. Off: the published protocol.
  bool ik = false;
  // The foot lock (eval::lock_feet_to_floor) after the tracked-point lock, as sage infer and the
  // tracker apply it: planted feet held, no sole under the floor. Off: the published protocol.
  bool foot_lock = false;
  engine::FootLockOptions foot_lock_options;  // the tracker's defaults
  // Where not empty, each sequence's prediction (T,132) 6D float32, as the predictor gives it
  // (before the lock), is written to this folder as <relative path without .npz>.npy: the
  // frames `sage metrics` and other tools can score again without a second inference.
  std::string predictions_dir;
  // Where not empty, a regular expression (ECMAScript) that sorts sequences into groups
  // (group_of) for a breakdown beside by_source, e.g. dataset-\d+_([a-z-]+)_ for the kind
  // of motion in Bandai-Namco names.
  std::string group_by;
};

// Sequences of DIR: from DIR/manifest.json (entries with "path" and "split"), else every .npz
// below DIR. Paths relative to DIR, sorted. `notes` receives the split fallback. A manifest
// entry leading outside DIR (an absolute path, "..") fails naming it: outputs mirror them.
std::vector<std::string> list_sequences(const std::string& data_dir, const std::string& split,
                                        std::vector<std::string>& notes);

// The files an evaluation of DIR reads, whatever the split: its manifest and every sequence
// (full paths), for outputs to be checked against.
std::vector<std::string> dataset_files(const std::string& data_dir);

// The source a sequence counts under: the first folder of its relative path, else `fallback`.
std::string source_of(const std::string& relative_path, const std::string& fallback);

// A group pattern compiled, failing naming `where` when it is not a regular expression.
std::regex group_pattern(const std::string& pattern, const std::string& where);

// The group of a sequence: the first capture group of the first match of `pattern` in its
// relative path, or the whole match when the pattern has no group; "other" when it does not
// match or the group is empty.
std::string group_of(const std::string& relative_path, const std::regex& pattern);

EvalReport evaluate_dataset(const std::string& data_dir, const Predictor& predictor,
                            const EvalOptions& options = {});

// JSON: {"data", "split", "settings", "units", "summary", "by_source", ["group_by", "by_group",]
// "sequences", "notes"}; every metric under its key (mpjre, upperre, ..., gt_foot_height). With
// grouping each sequence also names its "group".
nlohmann::ordered_json report_to_json(const EvalReport& report);
void write_report_json(const std::string& path, const EvalReport& report);  // atomic
nlohmann::ordered_json metrics_to_json(const Metrics& metrics);

// A table for the terminal: one row per metric, a column for all sequences and one per source.
std::string format_report_table(const EvalReport& report);

// The per-group breakdown for the terminal: one row per group with its sequences, frames and the
// main metrics (MPJPE, Lower PE, foot skating, contact precision/recall, float). Empty without
// grouping.
std::string format_group_table(const EvalReport& report);

}  // namespace sage::eval
