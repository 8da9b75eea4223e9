#include "eval/evaluate.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <map>
#include <regex>

#include "core/files.h"
#include "core/progress.h"
#include "eval/export.h"
#include "geometry/rotation.h"
#include "io/motion_npz.h"
#include "io/npy.h"
#include "sage/error.h"

namespace sage::eval {

namespace fs = std::filesystem;

namespace {

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

std::string folder_name(const std::string& dir) {
  auto p = fs::path(dir).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();
  return p.filename().string();
}

// Mean metrics per key (a source or a group), sorted by key.
std::vector<SourceSummary> summarise(const std::vector<SequenceResult>& results,
                                     const std::string SequenceResult::*key) {
  std::map<std::string, SourceSummary> summaries;
  std::map<std::string, std::vector<Metrics>> metrics;
  for (const auto& r : results) {
    auto& s = summaries[r.*key];
    s.source = r.*key;
    s.sequences += 1;
    s.frames += r.frames;
    metrics[r.*key].push_back(r.metrics);
  }
  std::vector<SourceSummary> out;
  for (auto& [name, s] : summaries) {
    s.mean = mean_over_sequences(metrics[name]);
    out.push_back(s);
  }
  return out;
}

nlohmann::ordered_json summaries_to_json(const std::vector<SourceSummary>& summaries) {
  nlohmann::ordered_json out = nlohmann::ordered_json::object();
  for (const auto& s : summaries) {
    auto j = metrics_to_json(s.mean);
    j["sequences"] = s.sequences;
    j["frames"] = s.frames;
    out[s.source] = j;
  }
  return out;
}

}  // namespace

at::Tensor prediction_to_rotations(const at::Tensor& prediction, int64_t frames, const std::string& where) {
  const int64_t J = geo::smpl::kNumJoints;
  if (!prediction.defined() || prediction.dim() != 2 ||
      (prediction.size(1) != J * 6 && prediction.size(1) != J * 3))
    fail(where, "expected a prediction of shape (T,132) 6D or (T,66) axis-angle, got " +
                    (prediction.defined() ? c10::str(prediction.sizes()) : std::string("none")));
  if (!at::isFloatingType(prediction.scalar_type()))
    fail(where,
         "expected a floating-point prediction, got " + std::string(c10::toString(prediction.scalar_type())));
  if (prediction.size(0) != frames)
    fail(where, "prediction has " + std::to_string(prediction.size(0)) + " frames but the sequence has " +
                    std::to_string(frames));
  auto p = prediction.detach().to(at::kCPU, at::kDouble);
  if (!at::isfinite(p).all().item<bool>()) fail(where, "prediction holds NaN or Inf");
  const int64_t T = p.size(0);
  if (p.size(1) == J * 6) return geo::sixd_to_matrix(p.view({T, J, 6}));
  return geo::axis_angle_to_matrix(p.view({T, J, 3}));
}

at::Tensor read_prediction(const std::string& path) {
  if (std::filesystem::path(path).extension() == ".npz") {
    auto npz = io::read_npz(path);
    const auto& poses = io::npz_get(npz, "poses", path);
    if (poses.is_string()) fail(path + "[poses]", "expected a numeric array");
    auto t = poses.tensor;
    // AMASS files carry hand joints after the 22 body joints; the body is the first 66 values.
    if (t.dim() == 2 && t.size(1) > 66 && t.size(1) != 132) t = t.narrow(1, 0, 66);
    // A motion `sage infer` wrote: rotations relative to its T-pose, back to the model's rest.
    return io::poses_in_model_frames(npz, t, path);
  }
  auto value = io::read_npy(path);
  if (value.is_string()) fail(path, "expected a numeric array, got " + io::npy_describe(value));
  return value.tensor;
}

Metrics evaluate_sequence(const data::PreparedSequence& sequence, const at::Tensor& predicted_rotations,
                          const std::string& where) {
  const int64_t T = sequence.num_frames();
  auto pred_rotations = predicted_rotations.to(at::kCPU, at::kDouble);
  if (pred_rotations.dim() != 4 || pred_rotations.size(0) != T)
    fail(where, "expected predicted rotations of shape (" + std::to_string(T) + ",22,3,3), got " +
                    c10::str(predicted_rotations.sizes()));
  auto head = sequence.head_transform.to(at::kDouble).select(-1, 3).narrow(-1, 0, 3);
  auto pred_positions = place_by_head(sequence.skeleton, pred_rotations, head);
  auto pred_aa = geo::matrix_to_axis_angle(pred_rotations);
  auto gt_aa = at::cat({sequence.root_orient.to(at::kDouble).view({T, 1, 3}),
                        sequence.pose_body.to(at::kDouble).view({T, 21, 3})},
                       1);
  return compute_metrics(gt_aa, sequence.joints_world, pred_aa, pred_positions, sequence.fps, where);
}

std::string source_of(const std::string& relative_path, const std::string& fallback) {
  auto parts = fs::path(relative_path).lexically_normal();
  auto first = parts.begin();
  if (first == parts.end() || std::next(first) == parts.end()) return fallback;
  return first->string();
}

std::regex group_pattern(const std::string& pattern, const std::string& where) {
  try {
    return std::regex(pattern, std::regex::ECMAScript);
  } catch (const std::regex_error& e) {
    fail(where, "'" + pattern + "' is not a regular expression: " + e.what());
  }
}

std::string group_of(const std::string& relative_path, const std::regex& pattern) {
  std::smatch match;
  if (!std::regex_search(relative_path, match, pattern)) return "other";
  const std::string group = pattern.mark_count() > 0 ? match[1].str() : match[0].str();
  return group.empty() ? "other" : group;
}

namespace {

struct Listing {
  std::vector<std::string> all, in_split;  // relative paths
  bool from_manifest = false;
};

Listing read_listing(const std::string& data_dir, const std::string& split) {
  if (!fs::is_directory(data_dir)) fail(data_dir, "not a folder of prepared sequences");
  const fs::path manifest_path = fs::path(data_dir) / "manifest.json";
  Listing listing;
  listing.from_manifest = fs::exists(manifest_path);
  if (listing.from_manifest) {
    const std::string where = manifest_path.string();
    nlohmann::json manifest;
    try {
      manifest = nlohmann::json::parse(read_file(where));
    } catch (const nlohmann::json::exception& e) {
      fail(where, std::string("invalid JSON: ") + e.what());
    }
    if (!manifest.is_object() || !manifest.contains("sequences") || !manifest["sequences"].is_array())
      fail(where, "expected an object with a \"sequences\" array");
    const auto& entries = manifest["sequences"];
    for (size_t i = 0; i < entries.size(); ++i) {
      const auto& e = entries[i];
      const std::string at = where + "[sequences." + std::to_string(i) + "]";
      if (!e.is_object() || !e.contains("path") || !e["path"].is_string())
        fail(at, "expected an object with a string \"path\"");
      const std::string path = e["path"].get<std::string>();
      // Predictions are written to <--prediction-dir>/<path>: a path must stay inside the folder.
      const fs::path normal = fs::path(path).lexically_normal();
      if (path.empty() || normal.is_absolute() || normal.has_root_name() || *normal.begin() == "..")
        fail(at + ".path", "'" + path + "' leads outside " + data_dir + "; expected a path relative to it");
      listing.all.push_back(path);
      if (e.contains("split") && e["split"].is_string() && e["split"].get<std::string>() == split)
        listing.in_split.push_back(path);
    }
  } else {
    for (const auto& entry : fs::recursive_directory_iterator(data_dir))
      if (entry.is_regular_file() && entry.path().extension() == ".npz")
        listing.all.push_back(fs::relative(entry.path(), data_dir).string());
  }
  return listing;
}

}  // namespace

std::vector<std::string> list_sequences(const std::string& data_dir, const std::string& split,
                                        std::vector<std::string>& notes) {
  Listing listing = read_listing(data_dir, split);
  if (!listing.from_manifest)
    notes.push_back("no manifest.json in " + data_dir + ": evaluating every .npz below it");
  if (listing.all.empty()) fail(data_dir, "no prepared sequences found");
  std::vector<std::string> selected = std::move(listing.in_split);
  if (selected.empty()) {
    if (listing.from_manifest)
      notes.push_back("no sequence in split '" + split + "': evaluating all " +
                      std::to_string(listing.all.size()) + " sequences");
    selected = listing.all;
  }
  std::sort(selected.begin(), selected.end());
  return selected;
}

std::vector<std::string> dataset_files(const std::string& data_dir) {
  std::vector<std::string> files = {(fs::path(data_dir) / "manifest.json").string()};
  for (const auto& relative : read_listing(data_dir, "").all)
    files.push_back((fs::path(data_dir) / relative).string());
  return files;
}

EvalReport evaluate_dataset(const std::string& data_dir, const Predictor& predictor,
                            const EvalOptions& options) {
  const auto wall_start = std::chrono::steady_clock::now();
  EvalReport report;
  report.data_dir = data_dir;
  report.split = options.split;
  report.group_by = options.group_by;
  std::regex pattern;  // compiled before any inference, so a bad pattern fails at once
  if (!report.group_by.empty()) pattern = group_pattern(report.group_by, "group_by");
  auto paths = list_sequences(data_dir, options.split, report.notes);
  if (options.max_sequences > 0 && int64_t(paths.size()) > options.max_sequences) {
    report.notes.push_back("evaluating the first " + std::to_string(options.max_sequences) + " of " +
                           std::to_string(paths.size()) + " sequences");
    paths.resize(size_t(options.max_sequences));
  }
  std::unique_ptr<Progress> progress;
  if (options.progress) progress = std::make_unique<Progress>("eval", int64_t(paths.size()), "seq");
  const std::string fallback_source = folder_name(data_dir);
  std::vector<std::string> skipped;
  for (const auto& relative : paths) {
    const std::string path = (fs::path(data_dir) / relative).string();
    auto sequence = data::read_sequence(path);
    const int64_t T = sequence.num_frames();
    if (T < kMinMetricFrames) {
      skipped.push_back(relative + " (" + std::to_string(T) + " frames)");
      if (progress) progress->advance();
      continue;
    }
    SequenceResult result;
    result.path = relative;
    result.source = source_of(relative, fallback_source);
    if (!report.group_by.empty()) result.group = group_of(relative, pattern);
    result.frames = T;
    const auto start = std::chrono::steady_clock::now();
    at::Tensor prediction;
    {
      torch::NoGradGuard no_grad;
      prediction = predictor(sequence.sparse.to(at::kFloat));
      prediction = prediction.to(at::kCPU);  // waits for the device, so the timing is honest
    }
    result.predict_seconds = seconds_since(start);
    if (!options.predictions_dir.empty()) {
      fs::path out = fs::path(options.predictions_dir) / relative;
      out.replace_extension(".npy");
      fs::create_directories(out.parent_path());
      io::write_npy(out.string(), prediction.to(at::kFloat).contiguous());
    }
    at::Tensor rotations = prediction_to_rotations(prediction, T, path);
    if (options.ik) rotations = lock_to_sparse(sequence.skeleton, rotations, sequence.sparse);
    if (options.foot_lock)
      rotations =
          lock_feet_to_floor(sequence.skeleton, rotations, sequence.sparse, options.foot_lock_options);
    result.metrics = evaluate_sequence(sequence, rotations, path);
    report.frames += T;
    report.predict_seconds += result.predict_seconds;
    report.sequences.push_back(std::move(result));
    if (progress) {
      // The pass's own rate (inference and metrics): a replay of kept predictions infers nothing.
      const double seconds = progress->elapsed_seconds();
      char extra[64];
      std::snprintf(extra, sizeof extra, "%.0f frames/s", seconds > 0 ? report.frames / seconds : 0.0);
      progress->advance(1, extra);
    }
  }
  if (progress) progress->finish();
  if (!skipped.empty()) {
    std::string list;
    for (const auto& s : skipped) list += (list.empty() ? "" : ", ") + s;
    report.notes.push_back("skipped " + std::to_string(skipped.size()) + " sequence(s) under " +
                           std::to_string(kMinMetricFrames) + " frames: " + list);
  }
  if (report.sequences.empty()) fail(data_dir, "no sequence long enough to evaluate");

  std::vector<Metrics> all;
  for (const auto& r : report.sequences) all.push_back(r.metrics);
  report.mean = mean_over_sequences(all);
  report.by_source = summarise(report.sequences, &SequenceResult::source);
  if (!report.group_by.empty()) report.by_group = summarise(report.sequences, &SequenceResult::group);
  report.wall_seconds = seconds_since(wall_start);
  return report;
}

nlohmann::ordered_json metrics_to_json(const Metrics& metrics) {
  nlohmann::ordered_json j = nlohmann::ordered_json::object();
  for (const auto& f : metric_fields()) j[f.key] = metrics.*f.value;
  return j;
}

nlohmann::ordered_json report_to_json(const EvalReport& report) {
  nlohmann::ordered_json units = nlohmann::ordered_json::object();
  for (const auto& f : metric_fields()) units[f.key] = f.unit;
  auto summary = metrics_to_json(report.mean);
  summary["sequences"] = report.sequences.size();
  summary["frames"] = report.frames;
  summary["predict_seconds"] = report.predict_seconds;
  summary["wall_seconds"] = report.wall_seconds;
  summary["frames_per_second"] = report.frames_per_second();
  nlohmann::ordered_json sequences = nlohmann::ordered_json::array();
  for (const auto& r : report.sequences) {
    nlohmann::ordered_json j = {{"path", r.path}, {"source", r.source}};
    if (!report.group_by.empty()) j["group"] = r.group;
    j["frames"] = r.frames;
    j["predict_seconds"] = r.predict_seconds;
    for (const auto& f : metric_fields()) j[f.key] = r.metrics.*f.value;
    sequences.push_back(j);
  }
  nlohmann::ordered_json out = {
      {"data", report.data_dir}, {"split", report.split}, {"settings", report.settings},
      {"units", units},          {"summary", summary},    {"by_source", summaries_to_json(report.by_source)}};
  if (!report.group_by.empty()) {
    out["group_by"] = report.group_by;
    out["by_group"] = summaries_to_json(report.by_group);
  }
  out["sequences"] = sequences;
  out["notes"] = report.notes;
  return out;
}

void write_report_json(const std::string& path, const EvalReport& report) {
  write_file_atomic(path, report_to_json(report).dump(1) + "\n");
}

std::string format_report_table(const EvalReport& report) {
  std::vector<std::pair<std::string, const Metrics*>> columns = {{"all", &report.mean}};
  if (report.by_source.size() > 1)
    for (const auto& s : report.by_source) columns.emplace_back(s.source, &s.mean);
  size_t width = 10;
  for (const auto& [name, m] : columns) width = std::max(width, name.size() + 2);
  auto label_of = [](const MetricField& f) { return std::string(f.key) + " (" + f.unit + ")"; };
  int label = 20;
  for (const auto& f : metric_fields()) label = std::max(label, int(label_of(f).size()) + 1);
  char buf[128];
  std::string out;
  std::snprintf(buf, sizeof buf, "%-*s", label, "metric");
  out += buf;
  for (const auto& [name, m] : columns) {
    std::snprintf(buf, sizeof buf, "%*s", int(width), name.c_str());
    out += buf;
  }
  out += "\n";
  for (const auto& f : metric_fields()) {
    std::snprintf(buf, sizeof buf, "%-*s", label, label_of(f).c_str());
    out += buf;
    for (const auto& [name, m] : columns) {
      std::snprintf(buf, sizeof buf, "%*.2f", int(width), m->*f.value);
      out += buf;
    }
    out += "\n";
  }
  std::snprintf(buf, sizeof buf, "%-*s", label, "sequences");
  out += buf;
  std::snprintf(buf, sizeof buf, "%*zu", int(width), report.sequences.size());
  out += buf;
  for (size_t c = 1; c < columns.size(); ++c) {
    std::snprintf(buf, sizeof buf, "%*lld", int(width),
                  static_cast<long long>(report.by_source[c - 1].sequences));
    out += buf;
  }
  out += "\n";
  // A scored prediction file (sage metrics) has no inference time to report.
  if (report.predict_seconds > 0)
    std::snprintf(buf, sizeof buf, "%lld frames, %.1f frames/s inference, %.1fs wall\n",
                  static_cast<long long>(report.frames), report.frames_per_second(), report.wall_seconds);
  else
    std::snprintf(buf, sizeof buf, "%lld frames\n", static_cast<long long>(report.frames));
  out += buf;
  return out;
}

std::string format_group_table(const EvalReport& report) {
  if (report.by_group.empty()) return "";
  struct Column {
    const char* title;
    double Metrics::*value;
  };
  const Column columns[] = {{"mpjpe", &Metrics::mpjpe},
                            {"lowerpe", &Metrics::lowerpe},
                            {"skate", &Metrics::pred_foot_skate},
                            {"gt_skate", &Metrics::gt_foot_skate},
                            {"contact_p", &Metrics::contact_precision},
                            {"contact_r", &Metrics::contact_recall},
                            {"bob", &Metrics::pred_float_bob},
                            {"gt_bob", &Metrics::gt_float_bob},
                            {"foot_h", &Metrics::pred_foot_height},
                            {"gt_foot_h", &Metrics::gt_foot_height}};
  int name_width = 6;
  for (const auto& g : report.by_group) name_width = std::max(name_width, int(g.source.size()) + 1);
  char buf[128];
  std::string out = "by group (" + report.group_by + "); skate cm/s, contact fraction, the rest cm\n";
  std::snprintf(buf, sizeof buf, "%-*s%6s%8s", name_width, "group", "seqs", "frames");
  out += buf;
  for (const auto& c : columns) {
    std::snprintf(buf, sizeof buf, "%10s", c.title);
    out += buf;
  }
  out += "\n";
  for (const auto& g : report.by_group) {
    std::snprintf(buf, sizeof buf, "%-*s%6lld%8lld", name_width, g.source.c_str(),
                  static_cast<long long>(g.sequences), static_cast<long long>(g.frames));
    out += buf;
    for (const auto& c : columns) {
      std::snprintf(buf, sizeof buf, "%10.2f", g.mean.*c.value);
      out += buf;
    }
    out += "\n";
  }
  return out;
}

}  // namespace sage::eval
