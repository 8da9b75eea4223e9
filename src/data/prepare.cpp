#include "data/prepare.h"

#include <ATen/Parallel.h>
#include <c10/util/Exception.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <regex>
#include <set>
#include <sstream>
#include <thread>
#include <tuple>

#include "core/files.h"
#include "core/progress.h"
#include "data/bvh_retarget.h"
#include "data/sequence.h"
#include "geometry/rotation.h"
#include "io/body_model.h"
#include "io/bvh.h"
#include "sage/error.h"

namespace fs = std::filesystem;

namespace sage::data {

namespace {

// Bump when the output format or the conversion changes, so re-runs rewrite old outputs.
constexpr const char* kFormat = "sage-prepared/1";

uint64_t stable_hash(const std::string& text, uint64_t seed) {
  uint64_t h = 1469598103934665603ull;  // FNV-1a
  for (unsigned char c : text) h = (h ^ c) * 1099511628211ull;
  uint64_t z = h ^ (seed * 0x9e3779b97f4a7c15ull);  // splitmix64 finaliser
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

std::regex compile_regex(const std::string& pattern, const std::string& option) {
  try {
    return std::regex(pattern);
  } catch (const std::regex_error& e) {
    fail(option, "invalid regular expression '" + pattern + "': " + e.what());
  }
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

std::string format_count(int64_t n) {
  std::string digits = std::to_string(n), out;
  for (size_t i = 0; i < digits.size(); ++i) {
    if (i && (digits.size() - i) % 3 == 0) out += ',';
    out += digits[i];
  }
  return out;
}

std::string file_stamp(const std::string& path) {
  std::error_code ec;
  auto canonical = fs::weakly_canonical(path, ec).string();
  auto size = fs::file_size(path, ec);
  auto time = fs::last_write_time(path, ec).time_since_epoch().count();
  return canonical + " size=" + std::to_string(size) + " mtime=" + std::to_string(time);
}

struct Job {
  std::string source;  // input path
  std::string output;  // relative output path
  std::string split;   // preset by a protocol ("train"/"test"), else empty
  std::string skip;    // reason to skip without converting
};

struct Converted {
  PreparedSequence sequence;
  std::string units, resampling;
};
using Converter = std::function<Converted(const std::string& source)>;

void validate_split_options(const SplitOptions& o) {
  if (o.val_fraction < 0 || o.test_fraction < 0 || o.val_fraction + o.test_fraction > 1)
    fail("--val-fraction/--test-fraction", "fractions must be >= 0 and sum to at most 1");
  for (const auto& [split, regex] : o.rules)
    if (split.empty() || split.find_first_of("/\\ ") != std::string::npos || regex.empty())
      fail("--split " + split + "=" + regex,
           "expected NAME=REGEX with a split name (no slashes or spaces) and a regex");
}

// Fills in the split of every job that converts: protocol presets first (validation drawn from
// their train part), otherwise assign_splits over all jobs, so a failing file never moves others.
void assign_job_splits(std::vector<Job>& jobs, const SplitOptions& options) {
  std::vector<size_t> open;
  for (size_t i = 0; i < jobs.size(); ++i)
    if (jobs[i].skip.empty() && (jobs[i].split.empty() || jobs[i].split == "train")) open.push_back(i);
  bool preset = std::any_of(jobs.begin(), jobs.end(), [](const Job& j) { return !j.split.empty(); });
  SplitOptions o = options;
  if (preset) o.test_fraction = 0;  // the protocol's test lists are the test set
  std::vector<std::string> keys;
  for (size_t i : open) keys.push_back(jobs[i].output);
  auto splits = assign_splits(keys, o);
  for (size_t k = 0; k < open.size(); ++k) jobs[open[k]].split = splits[k];
}

std::string describe_error(const std::exception& e) {
  if (auto* c10 = dynamic_cast<const c10::Error*>(&e)) return c10->what_without_backtrace();
  return e.what();
}

FileOutcome process(const Job& job, const Converter& convert, const std::string& fingerprint,
                    const PrepareCommon& common) {
  FileOutcome outcome;
  outcome.source = job.source;
  outcome.output = job.output;
  outcome.split = job.split;
  if (!job.skip.empty()) {
    outcome.status = "skipped";
    outcome.reason = job.skip;
    return outcome;
  }
  const std::string out_path = (fs::path(common.out_dir) / job.output).string();
  try {
    std::error_code ec;
    if (!common.force && fs::exists(out_path, ec) &&
        fs::last_write_time(out_path, ec) >= fs::last_write_time(job.source, ec) && !ec) {
      try {
        auto existing = read_sequence(out_path);
        if (existing.prepare_options == fingerprint) {
          outcome.status = "up to date";
          outcome.frames = existing.num_frames();
          outcome.fps = existing.fps;
          outcome.fk_error = existing.fk_error;
          return outcome;
        }
      } catch (const std::exception&) {
        // An unreadable earlier output is simply rewritten.
      }
    }
    auto converted = convert(job.source);
    converted.sequence.prepare_options = fingerprint;
    write_sequence(out_path, converted.sequence);
    outcome.status = "written";
    outcome.frames = converted.sequence.num_frames();
    outcome.fps = converted.sequence.fps;
    outcome.fk_error = converted.sequence.fk_error;
    outcome.units = converted.units;
    outcome.resampling = converted.resampling;
  } catch (const std::exception& e) {
    outcome.status = "skipped";
    outcome.reason = describe_error(e);
  }
  return outcome;
}

void write_manifest(const PrepareReport& report, const std::string& kind, const std::string& fingerprint,
                    const PrepareCommon& common) {
  nlohmann::ordered_json sequences = nlohmann::ordered_json::array();
  nlohmann::ordered_json skipped = nlohmann::ordered_json::array();
  std::map<std::string, std::pair<int64_t, int64_t>> per_split;
  for (const auto& f : report.files) {
    if (f.status == "skipped") {
      skipped.push_back({{"source", f.source}, {"reason", f.reason}});
      continue;
    }
    nlohmann::ordered_json entry = {{"path", f.output},        {"source", f.source}, {"kind", kind},
                                    {"split", f.split},        {"frames", f.frames}, {"fps", f.fps},
                                    {"fk_error_m", f.fk_error}};
    if (!f.units.empty()) entry["units"] = f.units;
    if (!f.resampling.empty()) entry["resampling"] = f.resampling;
    sequences.push_back(entry);
    per_split[f.split].first += 1;
    per_split[f.split].second += f.frames;
  }
  nlohmann::ordered_json splits = nlohmann::ordered_json::object();
  for (const auto& [name, counts] : per_split)
    splits[name] = {{"sequences", counts.first}, {"frames", counts.second}};
  const auto& s = common.split;
  nlohmann::ordered_json manifest = {{"format", kFormat},
                                     {"kind", kind},
                                     {"options", fingerprint},
                                     {"split_options",
                                      {{"val_fraction", s.val_fraction},
                                       {"test_fraction", s.test_fraction},
                                       {"seed", s.seed},
                                       {"group_regex", s.group_regex},
                                       {"rules", s.rules}}},
                                     {"totals",
                                      {{"sequences", report.sequences},
                                       {"frames", report.frames},
                                       {"skipped", report.skipped},
                                       {"splits", splits},
                                       {"max_fk_error_m", report.max_fk_error}}},
                                     {"sequences", sequences},
                                     {"skipped", skipped}};
  write_file_atomic(report.manifest_path, manifest.dump(1) + "\n");
}

// The units and resampling notes of each output in the folder's manifest from an earlier run
// (none when there is no readable manifest).
std::map<std::string, std::pair<std::string, std::string>> earlier_conversion_notes(
    const std::string& manifest_path) {
  std::map<std::string, std::pair<std::string, std::string>> notes;
  try {
    const auto manifest = nlohmann::json::parse(read_file(manifest_path));
    for (const auto& entry : manifest.at("sequences"))
      notes[entry.at("path").get<std::string>()] = {entry.value("units", std::string()),
                                                    entry.value("resampling", std::string())};
  } catch (const std::exception&) {
    // No manifest yet, or one this run replaces anyway.
  }
  return notes;
}

// `other_inputs`: what the conversion reads beside the jobs' sources (a body model, a joint map).
PrepareReport run_jobs(std::vector<Job> jobs, const Converter& convert, const std::string& kind,
                       const std::string& fingerprint, const PrepareCommon& common,
                       const std::vector<std::string>& other_inputs) {
  auto start = std::chrono::steady_clock::now();
  if (common.out_dir.empty()) fail("--output", "an output folder is required");
  validate_split_options(common.split);
  // No output replaces an input (--output the input folder, --manifest naming a take).
  InputFiles inputs(other_inputs);
  for (const auto& job : jobs) inputs.add(job.source);
  const std::string manifest_path = (fs::path(common.out_dir) / common.manifest_name).string();
  require_not_an_input(manifest_path, inputs, "--manifest");
  for (auto& job : jobs) {
    const std::string out_path = (fs::path(common.out_dir) / job.output).string();
    if (const std::string* input = job.skip.empty() ? inputs.find(out_path) : nullptr)
      job.skip = "its output " + out_path + " is an input of this command (" + *input + ")";
  }

  // Two inputs must not write the same output.
  std::sort(jobs.begin(), jobs.end(), [](const Job& a, const Job& b) { return a.output < b.output; });
  std::map<std::string, std::string> owner;
  for (auto& job : jobs) {
    if (!job.skip.empty() || job.output.empty()) continue;
    auto [it, inserted] = owner.emplace(job.output, job.source);
    if (!inserted) job.skip = "same output path " + job.output + " as " + it->second;
  }
  assign_job_splits(jobs, common.split);

  std::set<std::string> folders = {common.out_dir};
  for (const auto& job : jobs) folders.insert((fs::path(common.out_dir) / job.output).parent_path().string());
  for (const auto& folder : folders) remove_stale_temporaries(folder);  // from a killed run

  std::vector<FileOutcome> outcomes(jobs.size());
  const auto earlier = earlier_conversion_notes(manifest_path);
  int workers = common.threads > 0 ? common.threads : int(std::max(1u, std::thread::hardware_concurrency()));
  workers = std::max(1, std::min<int>(workers, int(jobs.size())));
  std::optional<Progress> progress;
  if (!common.quiet) progress.emplace("prepare " + kind, int64_t(jobs.size()), "files");
  std::atomic<size_t> next{0};
  std::mutex mutex;
  const int saved_threads = at::get_num_threads();
  auto work = [&] {
    at::set_num_threads(1);  // files run in parallel; each one's tensors are small
    for (size_t i; (i = next++) < jobs.size();) {
      outcomes[i] = process(jobs[i], convert, fingerprint, common);
      std::lock_guard<std::mutex> lock(mutex);
      if (progress) progress->advance(1, fs::path(jobs[i].output).filename().string());
    }
  };
  std::vector<std::thread> pool;
  for (int w = 1; w < workers; ++w) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  at::set_num_threads(saved_threads);
  if (progress) progress->finish();
  // An output that is up to date keeps what the conversion that wrote it said.
  for (auto& f : outcomes) {
    auto it = earlier.find(f.output);
    if (f.status == "up to date" && it != earlier.end()) std::tie(f.units, f.resampling) = it->second;
  }

  PrepareReport report;
  std::stable_partition(outcomes.begin(), outcomes.end(),
                        [](const FileOutcome& f) { return f.status != "skipped"; });
  report.files = std::move(outcomes);
  for (const auto& f : report.files) {
    if (f.status == "skipped") {
      ++report.skipped;
      continue;
    }
    ++report.sequences;
    report.frames += f.frames;
    (f.status == "written" ? report.written : report.up_to_date) += 1;
    if (report.max_fk_error_file.empty() || f.fk_error > report.max_fk_error) {
      report.max_fk_error = f.fk_error;
      report.max_fk_error_file = f.output;
    }
  }
  // A manifest of nothing would pass for a prepared folder; the caller fails instead.
  if (report.sequences > 0) {
    report.manifest_path = manifest_path;
    write_manifest(report, kind, fingerprint, common);
  }
  report.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

// Non-empty, non-comment lines of a list file with their 1-based line numbers.
std::vector<std::pair<int, std::string>> read_list_file(const std::string& path) {
  std::vector<std::pair<int, std::string>> lines;
  std::istringstream in(read_file(path));
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    auto begin = line.find_first_not_of(" \t\r");
    if (begin == std::string::npos || line[begin] == '#') continue;
    auto end = line.find_last_not_of(" \t\r");
    lines.emplace_back(number, line.substr(begin, end - begin + 1));
  }
  return lines;
}

std::vector<std::string> list_files(const std::string& root,
                                    const std::function<bool(const std::string&)>& wanted) {
  std::vector<std::string> files;
  std::error_code ec;
  if (!fs::is_directory(root, ec)) fail(root, "not a folder");
  for (auto it = fs::recursive_directory_iterator(root, fs::directory_options::follow_directory_symlink, ec);
       it != fs::recursive_directory_iterator(); it.increment(ec)) {
    if (ec) fail(root, "cannot list: " + ec.message());
    if (it->is_regular_file() && wanted(lower(it->path().filename().string())))
      files.push_back(it->path().string());
  }
  std::sort(files.begin(), files.end());
  return files;
}

std::string relative_to(const std::string& path, const std::string& root) {
  return fs::path(path).lexically_relative(root).generic_string();
}

// AMASS folder names of protocol 2's datasets, with the other names they ship under.
const std::vector<std::vector<std::string>> kProtocol2Train = {{"accad"},
                                                               {"bmlmovi"},
                                                               {"bmlrub", "biomotionlab_ntroje"},
                                                               {"cmu"},
                                                               {"ekut"},
                                                               {"eyes_japan_dataset", "eyes_japan"},
                                                               {"kit"},
                                                               {"mpi_hdm05", "hdm05"},
                                                               {"mpi_limits", "poseprior"},
                                                               {"mpi_mosh", "mosh"},
                                                               {"sfu"},
                                                               {"totalcapture"}};
const std::vector<std::vector<std::string>> kProtocol2Test = {{"humaneva"},
                                                              {"transitions_mocap", "transitions"}};

bool in_datasets(const std::string& dataset, const std::vector<std::vector<std::string>>& sets) {
  for (const auto& names : sets)
    for (const auto& name : names)
      if (lower(dataset) == name) return true;
  return false;
}

std::vector<Job> amass_jobs(const AmassOptions& options, int64_t& excluded) {
  std::vector<Job> jobs;
  auto add = [&](const std::string& path, const std::string& split) {
    Job job;
    job.source = path;
    job.output = relative_to(path, options.root);
    job.split = split;
    if (fs::path(path).filename() == "shape.npz") job.skip = "body shape file (no motion)";
    jobs.push_back(job);
  };
  if (options.protocol == 1) {
    if (options.splits_dir.empty()) fail("--protocol 1", "needs --splits DIR with the list files");
    int lists = 0;
    for (const auto& list : list_files(options.splits_dir, [](const std::string& name) {
           return ends_with(name, "_train.txt") || ends_with(name, "_test.txt");
         })) {
      ++lists;
      const std::string split = ends_with(lower(list), "_train.txt") ? "train" : "test";
      for (const auto& [line, entry] : read_list_file(list)) {
        auto path = (fs::path(options.root) / entry).string();
        std::error_code ec;
        if (fs::is_regular_file(path, ec)) {
          add(path, split);
        } else {
          Job job;
          job.source = path;
          job.skip = "listed in " + list + " line " + std::to_string(line) + ", not found";
          jobs.push_back(job);
        }
      }
    }
    if (!lists) fail(options.splits_dir, "no <dataset>_train.txt / _test.txt list files");
    return jobs;
  }
  auto files = list_files(options.root, [](const std::string& n) { return ends_with(n, ".npz"); });
  for (const auto& path : files) {
    if (options.protocol == 2) {
      auto rel = fs::path(relative_to(path, options.root));
      auto dataset = rel.begin()->string();
      if (in_datasets(dataset, kProtocol2Train))
        add(path, "train");
      else if (in_datasets(dataset, kProtocol2Test))
        add(path, "test");
      else
        ++excluded;
    } else {
      add(path, "");
    }
  }
  return jobs;
}

}  // namespace

std::vector<std::string> assign_splits(const std::vector<std::string>& keys, const SplitOptions& options) {
  validate_split_options(options);
  std::optional<std::regex> group;
  if (!options.group_regex.empty()) group = compile_regex(options.group_regex, "--group-regex");
  std::vector<std::pair<std::string, std::regex>> rules;
  for (const auto& [split, regex] : options.rules)
    rules.emplace_back(split, compile_regex(regex, "--split " + split + "=" + regex));

  std::vector<std::string> splits(keys.size()), group_of(keys.size());
  std::set<std::string> group_set;
  for (size_t i = 0; i < keys.size(); ++i) {
    for (const auto& [split, regex] : rules)
      if (std::regex_search(keys[i], regex)) {
        splits[i] = split;
        break;
      }
    if (!splits[i].empty()) continue;
    group_of[i] = keys[i];
    std::smatch m;
    if (group && std::regex_search(keys[i], m, *group))
      group_of[i] = m.size() > 1 && m[1].matched ? m[1].str() : m[0].str();
    group_set.insert(group_of[i]);
  }
  std::vector<std::string> groups(group_set.begin(), group_set.end());
  std::stable_sort(groups.begin(), groups.end(), [&](const std::string& a, const std::string& b) {
    return stable_hash(a, options.seed) < stable_hash(b, options.seed);
  });
  const int64_t n = int64_t(groups.size());
  auto count = [&](double fraction, int64_t available) {
    int64_t c = std::llround(double(n) * fraction);
    if (fraction > 0 && c == 0 && available > 1) c = 1;
    return std::min(c, available);
  };
  const int64_t n_test = count(options.test_fraction, n);
  const int64_t n_val = count(options.val_fraction, n - n_test);
  std::map<std::string, std::string> split_of_group;
  for (int64_t g = 0; g < n; ++g)
    split_of_group[groups[g]] = g < n_test ? "test" : g < n_test + n_val ? "validation" : "train";
  for (size_t i = 0; i < keys.size(); ++i)
    if (splits[i].empty()) splits[i] = split_of_group[group_of[i]];
  return splits;
}

std::string PrepareReport::summary() const {
  std::ostringstream out;
  char buf[256];
  out << format_count(sequences + skipped) << " files: " << format_count(written) << " written, "
      << format_count(up_to_date) << " up to date, " << format_count(skipped) << " skipped\n";
  std::map<std::string, std::pair<int64_t, int64_t>> per_split;
  std::map<std::string, int64_t> units, resampling;
  double seconds_of_motion = 0;
  for (const auto& f : files) {
    if (f.status == "skipped") continue;
    per_split[f.split].first += 1;
    per_split[f.split].second += f.frames;
    if (!f.units.empty()) ++units[f.units];
    if (!f.resampling.empty()) ++resampling[f.resampling];
    if (f.fps > 0) seconds_of_motion += f.frames / f.fps;
  }
  out << "sequences " << format_count(sequences) << ", frames " << format_count(frames) << " ("
      << format_duration(seconds_of_motion) << " of motion)\n";
  out << "splits:";
  for (const auto& [name, c] : per_split)
    out << "  " << name << " " << format_count(c.first) << " sequences / " << format_count(c.second)
        << " frames";
  out << "\n";
  auto tally = [&](const char* label, const std::map<std::string, int64_t>& counts) {
    if (counts.empty()) return;
    out << label << ":";
    for (const auto& [name, c] : counts) out << "  " << name << " x" << c;
    out << "\n";
  };
  tally("units", units);
  tally("frame rate", resampling);
  std::vector<const FileOutcome*> worst;
  for (const auto& f : files)
    if (f.status != "skipped") worst.push_back(&f);
  std::sort(worst.begin(), worst.end(),
            [](const FileOutcome* a, const FileOutcome* b) { return a->fk_error > b->fk_error; });
  std::snprintf(buf, sizeof buf, "largest FK error of the mapped joints: %.3g m", max_fk_error);
  out << buf;
  if (!max_fk_error_file.empty() && max_fk_error > 0) out << " (" << max_fk_error_file << ")";
  out << "\n";
  for (size_t i = 0; i < worst.size() && i < 5 && worst[i]->fk_error > 0; ++i) {
    std::snprintf(buf, sizeof buf, "  %.4f m  ", worst[i]->fk_error);
    out << buf << worst[i]->output << "\n";
  }
  for (const auto& f : files)
    if (f.status == "skipped") out << "skipped " << f.source << ": " << f.reason << "\n";
  if (excluded)
    out << format_count(excluded) << " files under the root are outside the protocol's datasets\n";
  out << "wall time " << format_duration(wall_seconds) << "; manifest "
      << (manifest_path.empty() ? "not written (no sequence)" : manifest_path) << "\n";
  return out.str();
}

PrepareReport prepare_amass(const AmassOptions& options, const PrepareCommon& common) {
  if (options.protocol < 0 || options.protocol > 3)
    fail("--protocol", "expected 1, 2 or 3, got " + std::to_string(options.protocol));
  require_regular_file(options.body_model);
  std::error_code ec;
  if (!fs::is_directory(options.root, ec)) fail(options.root, "AMASS root is not a folder");
  const auto body = io::load_body_model(options.body_model);
  const auto skeleton = body.body_skeleton();

  int64_t excluded = 0;
  auto jobs = amass_jobs(options, excluded);
  PrepareCommon c = common;
  if (options.protocol == 3) c.split.test_fraction = 0.1;  // protocol 3: random 90/10 by file

  const std::string fingerprint = std::string(kFormat) + "; amass; body model " +
                                  file_stamp(options.body_model) +
                                  "; zero shape; stride round(fps/60); first frame dropped";
  Converter convert = [&](const std::string& path) {
    auto motion = io::load_amass(path);
    const auto& poses = motion.poses;
    if (poses.dim() != 2 || poses.size(1) < 66)
      fail(path + "[poses]", "expected (T,>=66) axis-angle, got " + c10::str(poses.sizes()));
    if (motion.trans.sizes() != at::IntArrayRef({poses.size(0), 3}))
      fail(path + "[trans]",
           "expected (" + std::to_string(poses.size(0)) + ",3), got " + c10::str(motion.trans.sizes()));
    if (!(motion.fps > 0)) fail(path + "[mocap_framerate]", "frame rate must be positive");
    const int64_t stride = std::max<int64_t>(1, std::llround(motion.fps / kTargetFps));
    auto idx = at::arange(0, poses.size(0), stride, at::kLong);
    const int64_t T = idx.size(0);
    auto aa = poses.index_select(0, idx).narrow(1, 0, 66).to(at::kDouble).reshape({T, 22, 3});
    auto trans = motion.trans.index_select(0, idx).to(at::kDouble);
    Converted out;
    out.sequence =
        build_sequence(geo::axis_angle_to_matrix(aa), trans, skeleton, motion.fps / double(stride), true);
    char buf[96];
    std::snprintf(buf, sizeof buf, "%g fps, stride %lld", motion.fps, (long long)stride);
    out.sequence.source = "amass " + path + " (" + buf + ")";
    return out;
  };
  auto report = run_jobs(std::move(jobs), convert, "amass", fingerprint, c, {options.body_model});
  report.excluded = excluded;
  return report;
}

PrepareReport prepare_bvh(const BvhOptions& options, const PrepareCommon& common) {
  if (options.inputs.empty()) fail("--input", "at least one BVH file or folder is required");
  if (options.scale < 0) fail("--scale", "must be positive");
  std::optional<JointMap> map;
  std::string map_text = "auto";
  if (!options.map_path.empty()) {
    map = load_joint_map(options.map_path);
    map_text = "map " + file_stamp(options.map_path);
  }
  std::vector<Job> jobs;
  auto is_bvh = [](const std::string& name) { return ends_with(name, ".bvh") || ends_with(name, ".bvh.gz"); };
  for (const auto& input : options.inputs) {
    std::error_code ec;
    if (fs::is_directory(input, ec)) {
      for (const auto& path : list_files(input, is_bvh))
        jobs.push_back({path, relative_to(path, input), "", ""});
    } else {
      require_regular_file(input);
      jobs.push_back({input, fs::path(input).filename().string(), "", ""});
    }
  }
  for (auto& job : jobs) {
    // x.bvh.gz / x.bvh -> x.npz
    std::string out = job.output;
    if (ends_with(lower(out), ".gz")) out.resize(out.size() - 3);
    if (ends_with(lower(out), ".bvh")) out.resize(out.size() - 4);
    job.output = out + ".npz";
  }
  char scale_text[64];
  std::snprintf(scale_text, sizeof scale_text, "%.17g", options.scale);
  const std::string fingerprint = std::string(kFormat) + "; bvh; joint map " + map_text + "; scale " +
                                  (options.scale > 0 ? scale_text : "auto") +
                                  "; y-up to z-up; 60 fps; first frame dropped";
  BvhRetargetOptions retarget;
  retarget.map = map ? &*map : nullptr;
  retarget.scale = options.scale;
  Converter convert = [&](const std::string& path) {
    auto motion = io::read_bvh(path);
    auto result = retarget_bvh(motion, path, retarget);
    Converted out;
    out.sequence = std::move(result.sequence);
    char buf[64];
    std::snprintf(buf, sizeof buf, "%g fps", result.source_fps);
    out.sequence.source = "bvh " + path + " (" + result.map.naming + " naming, " + result.units.description +
                          ", " + std::to_string(result.source_frames) + " frames at " + buf + ", " +
                          result.resampling + ")";
    out.units = result.units.name;
    out.resampling = result.resampling;
    return out;
  };
  return run_jobs(std::move(jobs), convert, "bvh", fingerprint, common, {options.map_path});
}

}  // namespace sage::data
