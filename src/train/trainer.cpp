#include "train/trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <map>
#include <set>
#include <sstream>

#include "core/files.h"
#include "engine/backend.h"
#include "core/progress.h"
#include "model/runtime.h"
#include "eval/metrics.h"
#include "io/model_file.h"
#include "render/plot.h"
#include "model/state_dict.h"
#include "sage/error.h"
#include "train/stage_loop.h"

namespace sage::train {

namespace fs = std::filesystem;
using json = nlohmann::json;

std::atomic<bool>& interrupt_flag() {
  static std::atomic<bool> flag{false};
  return flag;
}

const std::vector<Stage>& all_stages() {
  static const std::vector<Stage> stages{Stage::VqvaeUpper,     Stage::VqvaeLower, Stage::DiffusionUpper,
                                         Stage::DiffusionLower, Stage::Decoder,    Stage::Refiner};
  return stages;
}

std::string stage_command(Stage stage) {
  switch (stage) {
    case Stage::VqvaeUpper: return "sage train vqvae --part upper";
    case Stage::VqvaeLower: return "sage train vqvae --part lower";
    case Stage::DiffusionUpper: return "sage train diffusion --part upper";
    case Stage::DiffusionLower: return "sage train diffusion --part lower";
    case Stage::Decoder: return "sage train decoder";
    case Stage::Refiner: return "sage train refiner";
  }
  return "?";
}

std::string stage_name(Stage stage) {
  switch (stage) {
    case Stage::VqvaeUpper: return "vqvae-upper";
    case Stage::VqvaeLower: return "vqvae-lower";
    case Stage::DiffusionUpper: return "diffusion-upper";
    case Stage::DiffusionLower: return "diffusion-lower";
    case Stage::Decoder: return "decoder";
    case Stage::Refiner: return "refiner";
  }
  return "?";
}

Stage parse_stage(const std::string& name, const std::string& where) {
  std::string known;
  for (Stage stage : all_stages()) {
    if (stage_name(stage) == name) return stage;
    known += (known.empty() ? "" : ", ") + stage_name(stage);
  }
  fail(where, "unknown stage '" + name + "'; expected one of " + known);
}

namespace detail {

namespace {

constexpr const char* kCheckpoint = "checkpoint.pt";
constexpr const char* kWeights = "weights.sage";
constexpr const char* kBestWeights = "best.sage";

// The network a stage creates (the others it reads or fine-tunes).
std::string stage_module(Stage stage) {
  switch (stage) {
    case Stage::VqvaeUpper: return "vqvae_upper";
    case Stage::VqvaeLower: return "vqvae_lower";
    case Stage::DiffusionUpper: return "diffusion_upper";
    case Stage::DiffusionLower: return "diffusion_lower";
    case Stage::Decoder: return "decoder";
    case Stage::Refiner: return "refiner";
  }
  return "?";
}

// Loads the tensors "<module>.<key>" of a weights file into `modules` (those the file holds);
// fails on a tensor of no module among them. A module in `may_start_fresh` whose keys or shapes
// differ from the file's keeps its fresh initialisation (reported) instead of failing.
void load_module_weights(const std::string& path, const NamedModules& modules,
                         const std::set<std::string>& may_start_fresh = {}) {
  io::ModelFile file = io::load_model_file(path);
  std::map<std::string, model::NamedTensors> by_module;
  for (auto& [name, tensor] : file.tensors) {
    const auto dot = name.find('.');
    if (dot == std::string::npos) fail(path, "tensor '" + name + "' names no module");
    by_module[name.substr(0, dot)].emplace_back(name.substr(dot + 1), tensor);
  }
  for (const auto& [name, module] : modules) {
    auto it = by_module.find(name);
    if (it == by_module.end()) continue;
    if (may_start_fresh.count(name) && !model::state_dict_matches(*module, it->second)) {
      const int64_t module_tensors = int64_t(model::named_state(*module).size());
      const int64_t taken = model::load_shared_state(*module, it->second);
      if (taken > 0)  // another depth: the blocks both have start from the file's
        std::fprintf(stderr,
                     "%s: its %s has another depth than this run's configuration: %lld of the "
                     "%s's %lld tensors start from the file's of the same names, %lld fresh; %lld "
                     "of the file's %zu are left out\n",
                     path.c_str(), name.c_str(), (long long)taken, name.c_str(), (long long)module_tensors,
                     (long long)(module_tensors - taken), (long long)(int64_t(it->second.size()) - taken),
                     it->second.size());
      else
        std::fprintf(stderr,
                     "%s: its %s has other sizes than this run's configuration: the %s "
                     "starts from a fresh initialisation\n",
                     path.c_str(), name.c_str(), name.c_str());
      by_module.erase(it);
      continue;
    }
    model::load_state_dict(*module, it->second, path + " (" + name + ")");
    by_module.erase(it);
  }
  if (!by_module.empty()) fail(path, "unknown module '" + by_module.begin()->first + "'");
}

json load_run_document(const RunOptions& options, const std::string& config_path) {
  std::error_code ec;
  if (fs::is_regular_file(config_path, ec)) {
    json doc;
    try {
      doc = json::parse(read_file(config_path));
    } catch (const json::exception& e) {
      fail(config_path, std::string("invalid JSON: ") + e.what());
    }
    if (!options.config.empty()) {
      json preset = model::load_preset_document(options.config);
      if (preset["model"] != doc["model"])
        fail(config_path, "this run was made with another model configuration than --config " +
                              options.config + "; use a new --run folder");
    }
    return doc;
  }
  return model::load_preset_document(options.config.empty() ? "sage" : options.config);
}

}  // namespace

RunContext::RunContext(const RunOptions& options) : options_(options), device_(parse_device(options.device)) {
  if (options.run_dir.empty()) fail("--run", "a run folder is required");
  if (options.data_dir.empty()) fail("--data", "a folder of prepared sequences is required");
  fs::create_directories(options.run_dir);
  const std::string config_path = (fs::path(options.run_dir) / "config.json").string();
  std::error_code ec;
  if (options.resume && !fs::is_regular_file(config_path, ec))
    fail(options.run_dir,
         "nothing to resume: the folder holds no run (no config.json); start "
         "without --resume");
  document_ = load_run_document(options, config_path);
  const std::string recorded_init = document_.value("init_model", "");
  if (!options.init_model.empty()) {
    init_model_ = fs::absolute(options.init_model).lexically_normal().string();
    if (!recorded_init.empty() && recorded_init != init_model_)
      fail("--init",
           "this run started from " + recorded_init + ", not " + init_model_ + "; use a new --run folder");
    document_["init_model"] = init_model_;
  } else {
    init_model_ = recorded_init;
  }
  const std::string where = config_path;
  json train = train_config_to_json(train_config_from_json(document_.value("train", json::object()), where));
  train = apply_overrides(train, options.overrides);
  if (options.seed) train["seed"] = *options.seed;
  config_ = train_config_from_json(train, "--set");
  document_["train"] = train_config_to_json(config_);
  model_config_ = model::parse_model_config(document_.dump(), where);
  write_file_atomic(config_path, document_.dump(2) + "\n");
  bf16_ = config_.precision == "bf16" && device_.is_cpu() &&
          engine::backend_available(engine::Backend::Avx512Bf16);
  if (bf16_)
    precision_note_ = "precision: bf16 products (AVX512-BF16), float32 weights and losses";
  else if (config_.precision == "bf16")
    precision_note_ = std::string("precision: float32 (train.precision is bf16, but ") +
                      (device_.is_cpu() ? "this CPU has no AVX512-BF16)" : "bf16 is for CPUs only)");
  else
    precision_note_ = "precision: float32 (train.precision fp32)";
  torch::manual_seed(config_.seed);  // the initial weights
  model_ = model::SageModel(model_config_);
  if (!init_model_.empty()) {
    NamedModules modules;
    for (const auto& child : model_->named_children()) modules.emplace_back(child.key(), child.value().get());
    std::set<std::string> trained;
    for (Stage stage : options.stages.empty() ? all_stages() : options.stages)
      trained.insert(stage_module(stage));
    load_module_weights(init_model_, modules, trained);
  }
  model_->to(device_);
}

const MotionSet& RunContext::train_set() {
  if (!train_) {
    train_ = load_motion_set(options_.data_dir, "train", model_config_.window, 0, device_, config_.augment,
                             config_.seed);
    if (train_->size() == 0)
      fail(options_.data_dir, "no \"train\" sequences of at least " + std::to_string(model_config_.window) +
                                  " frames in manifest.json");
    if (train_->copies() > 0 && !options_.quiet)
      std::fprintf(stderr,
                   "train: %lld sequences and copies of them (train.augment): %lld mirrored, %lld reversed, "
                   "%lld at other speeds, %lld bent\n",
                   static_cast<long long>(train_->size() - train_->copies()),
                   static_cast<long long>(train_->mirrored_copies),
                   static_cast<long long>(train_->reversed_copies),
                   static_cast<long long>(train_->speed_copies), static_cast<long long>(train_->bent_copies));
  }
  return *train_;
}

const MotionSet& RunContext::validation_set() {
  if (!validation_)
    validation_ = load_motion_set(options_.data_dir, "validation", model_config_.window, 0, device_);
  return *validation_;
}

const MotionSet& RunContext::metric_set() {
  if (!metric_) {
    const MotionSet& all = validation_set();
    metric_ =
        select_sequences(all, random_subset(all, config_.validation.sequences, config_.validation.seed));
  }
  return *metric_;
}

const std::vector<Crop>& RunContext::validation_windows() {
  const MotionSet& set = validation_set();
  if (validation_windows_.empty() && set.size() > 0) {
    std::mt19937_64 rng(config_.validation.seed);
    const int64_t wanted = config_.validation.windows;
    const int64_t per_sequence = (wanted + set.size() - 1) / set.size();
    validation_windows_ = draw_crops(set, model_config_.window, per_sequence, rng);
    if (int64_t(validation_windows_.size()) > wanted) validation_windows_.resize(size_t(wanted));
  }
  return validation_windows_;
}

const std::vector<data::PreparedSequence>& RunContext::metric_sequences() {
  if (!metric_sequences_) {
    metric_sequences_.emplace();
    for (const auto& path : metric_set().paths)
      metric_sequences_->push_back(data::read_sequence((fs::path(options_.data_dir) / path).string()));
  }
  return *metric_sequences_;
}

std::string RunContext::stage_dir(Stage stage) const {
  return (fs::path(options_.run_dir) / stage_name(stage)).string();
}

bool RunContext::stage_finished(Stage stage) const {
  std::error_code ec;
  return fs::is_regular_file(fs::path(stage_dir(stage)) / kWeights, ec);
}

void RunContext::load_stage_weights(Stage stage) {
  const std::string path = (fs::path(stage_dir(stage)) / kWeights).string();
  if (!stage_finished(stage) && !init_model_.empty()) return;  // loaded at the start
  if (!stage_finished(stage))
    fail(path, "missing: train the " + stage_name(stage) + " stage first (" + stage_command(stage) +
                   " --run " + options_.run_dir + ")");
  NamedModules modules;
  for (const auto& child : model_->named_children()) modules.emplace_back(child.key(), child.value().get());
  load_module_weights(path, modules);
}

ObservedJoints RunContext::observed() const {
  ObservedJoints o;
  o.head = model_config_.sparse_joints.front();
  o.hands.assign(model_config_.sparse_joints.begin() + 1, model_config_.sparse_joints.end());
  return o;
}

std::unique_ptr<torch::optim::AdamW> make_adamw(const std::vector<torch::Tensor>& params,
                                                const OptimizerConfig& optimizer, double lr) {
  torch::optim::AdamWOptions options(lr);
  options.betas({optimizer.betas[0], optimizer.betas[1]});
  options.weight_decay(optimizer.weight_decay);
  return std::make_unique<torch::optim::AdamW>(params, options);
}

namespace {

std::string sampler_state(const std::mt19937_64& rng) {
  std::ostringstream out;
  out << rng;
  return out.str();
}

void restore_sampler(std::mt19937_64& rng, const std::string& state) {
  std::istringstream in(state);
  in >> rng;
}

// The epoch records as CSV (columns in order of first appearance) and as JSON lines.
void write_logs(const std::string& dir, const json& history) {
  std::vector<std::string> columns;
  for (const auto& record : history)
    for (const auto& item : record.items())
      if (std::find(columns.begin(), columns.end(), item.key()) == columns.end())
        columns.push_back(item.key());
  std::ostringstream csv, jsonl;
  for (size_t i = 0; i < columns.size(); ++i) csv << (i ? "," : "") << columns[i];
  csv << "\n";
  for (const auto& record : history) {
    for (size_t i = 0; i < columns.size(); ++i) {
      if (i) csv << ",";
      if (!record.contains(columns[i])) continue;
      const json& v = record[columns[i]];
      if (v.is_number_float()) {
        char buf[32];
        std::snprintf(buf, sizeof buf, "%.7g", v.get<double>());
        csv << buf;
      } else {
        csv << (v.is_string() ? v.get<std::string>() : v.dump());
      }
    }
    csv << "\n";
    jsonl << record.dump() << "\n";
  }
  write_file_atomic((fs::path(dir) / "log.csv").string(), csv.str());
  write_file_atomic((fs::path(dir) / "log.jsonl").string(), jsonl.str());
}

// loss.png (training and validation totals) and, where the stage has them, metrics.png.
void write_curves(const std::string& dir, const std::string& stage, const json& history) {
  std::vector<render::Series> losses, metrics;
  auto series_of = [&](const std::string& key) {
    render::Series s;
    s.name = key;
    for (const auto& record : history) {
      if (!record.contains(key)) continue;
      s.x.push_back(record["epoch"].get<double>());
      s.y.push_back(record[key].get<double>());
    }
    return s;
  };
  for (const char* key : {"train_total", "val_total", "val_sample"})
    if (!history.empty() && history.back().contains(key)) losses.push_back(series_of(key));
  for (const auto& field : eval::metric_fields()) {
    const std::string key = field.key;
    if (key.find("jitter") != std::string::npos) continue;  // m/s^3: another scale
    if (!history.empty() && history.back().contains(key)) metrics.push_back(series_of(key));
  }
  render::PlotOptions options;
  options.x_label = "epoch";
  options.log_y = true;
  options.title = stage + ": loss";
  options.y_label = "loss";
  if (!losses.empty()) render::plot_curves(losses, (fs::path(dir) / "loss.png").string(), options);
  options.title = stage + ": validation metrics";
  options.y_label = "cm, deg, cm/s";
  if (!metrics.empty()) render::plot_curves(metrics, (fs::path(dir) / "metrics.png").string(), options);
}

std::string running_summary(const std::vector<std::pair<std::string, double>>& sums, int64_t n) {
  std::ostringstream out;
  out.precision(4);
  for (size_t i = 0; i < sums.size() && i < 5; ++i)
    out << (i ? " " : "") << (sums[i].first == "total" ? "loss" : sums[i].first) << " "
        << sums[i].second / double(std::max<int64_t>(1, n));
  return out.str();
}

void set_learning_rate(torch::optim::Optimizer& optimizer, double lr) {
  for (auto& group : optimizer.param_groups())
    static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
}

// Each stage draws from its own seed, so a stage trained alone matches the same stage of
// `train all`.
uint64_t stage_seed(const RunContext& run, Stage stage) {
  return run.config().seed * 1000003ULL + uint64_t(stage) + 1;
}

// One optimizer step on crops [begin, begin + count) of `plan`; the step's loss terms.
LossTerms optimizer_step(StageSpec& spec, torch::optim::Optimizer& optimizer, const std::vector<Crop>& plan,
                         int64_t begin, int64_t count, int64_t epoch) {
  LossTerms terms = spec.step(plan, begin, count, epoch);
  // A non-finite loss would turn every weight NaN: stop before the step, while the checkpoint
  // still holds the last good weights.
  const double loss = terms.front().second.item<double>();
  if (!std::isfinite(loss))
    fail(std::string(stage_name(spec.stage)) + " epoch " + std::to_string(epoch + 1) + " step " +
             std::to_string(begin / std::max<int64_t>(1, count) + 1),
         std::string("the loss is ") + (std::isnan(loss) ? "NaN" : "infinite") +
             ": training stopped before this step changed the weights; the stage's checkpoint "
             "holds the last epoch's (check the data, then continue with --resume)");
  optimizer.zero_grad();
  terms.front().second.backward();
  optimizer.step();
  return terms;
}

// The record with the lowest "score" (the first of equals), null when none has one.
const json* best_record(const json& history) {
  const json* best = nullptr;
  for (const auto& r : history)
    if (r.contains("score") && (!best || r["score"].get<double>() < (*best)["score"].get<double>()))
      best = &r;
  return best;
}

// `shipped`: the history record of the weights written (the last epoch, or the selected one).
void save_weights(RunContext& run, const StageSpec& spec, const std::string& path, const json& shipped) {
  io::ModelFile file;
  file.config_json = run.document().dump();
  file.meta_json = json{
      {"stage", stage_name(spec.stage)},
      {"epochs", spec.epochs},
      {"training_data", run.options().data_dir},
      {"last_epoch",
       shipped}}.dump();
  for (const auto& [prefix, module] : spec.saved)
    for (const auto& [key, tensor] : model::named_state(*module))
      file.tensors.emplace_back(prefix + "." + key, tensor.detach().cpu());
  io::save_model_file(path, file, /*half_precision=*/false);
}

}  // namespace

StageResult run_stage(RunContext& run, StageSpec& spec) {
  StageResult result;
  result.stage = spec.stage;
  const auto started = std::chrono::steady_clock::now();
  const std::string name = stage_name(spec.stage);
  const std::string dir = run.stage_dir(spec.stage);
  fs::create_directories(dir);
  remove_stale_temporaries(dir);  // a checkpoint half-written when a run was killed
  remove_stale_temporaries(run.options().run_dir);
  const std::string checkpoint = (fs::path(dir) / kCheckpoint).string();
  const std::string weights = (fs::path(dir) / kWeights).string();
  const RunOptions& options = run.options();
  std::error_code ec;
  const bool have_checkpoint = fs::is_regular_file(checkpoint, ec);

  const uint64_t seed = stage_seed(run, spec.stage);
  std::mt19937_64 sampler(seed);
  torch::manual_seed(seed);
  int64_t epoch = 0, first_step = 0;
  int phase = spec.phase(0);
  std::vector<std::pair<std::string, double>> sums;
  json history = json::array();
  std::unique_ptr<torch::optim::AdamW> optimizer;
  if (have_checkpoint) {
    json info = read_checkpoint_info(checkpoint);
    phase = info.at("phase").get<int>();
    optimizer = spec.make_optimizer(phase);
    load_checkpoint(checkpoint, spec.saved, *optimizer, run.device());
    epoch = info.at("epoch").get<int64_t>();
    first_step = info.at("step").get<int64_t>();
    restore_sampler(sampler, info.at("sampler").get<std::string>());
    for (const auto& item : info.at("sums"))
      sums.emplace_back(item[0].get<std::string>(), item[1].get<double>());
    history = info.at("history");
    if (epoch >= spec.epochs && fs::is_regular_file(weights, ec)) {
      result.already_done = true;
      const json* best = spec.score ? best_record(history) : nullptr;
      if (best)
        result.last_epoch = *best;
      else if (!history.empty())
        result.last_epoch = history.back();
      if (!options.quiet) std::fprintf(stderr, "%s: already trained (%s)\n", name.c_str(), weights.c_str());
      return result;
    }
    if (!options.quiet)
      std::fprintf(stderr, "%s: resuming at epoch %lld step %lld\n", name.c_str(), (long long)epoch + 1,
                   (long long)first_step);
  } else {
    optimizer = spec.make_optimizer(phase);
  }

  auto save = [&](int64_t at_epoch, int64_t at_step, const std::string& epoch_start) {
    json sums_json = json::array();
    for (const auto& [key, value] : sums) sums_json.push_back({key, value});
    save_checkpoint(checkpoint, spec.saved, *optimizer, run.device(),
                    {{"stage", name},
                     {"epoch", at_epoch},
                     {"step", at_step},
                     {"phase", phase},
                     {"sampler", epoch_start},
                     {"sums", sums_json},
                     {"history", history}});
  };

  // Best-epoch selection: the starting weights are the first candidate.
  const std::string best_weights = (fs::path(dir) / kBestWeights).string();
  if (spec.score && history.empty()) {
    json start = {{"epoch", 0}, {"phase", phase}, {"lr", 0.0}, {"steps", 0}};
    {
      torch::NoGradGuard no_grad;
      for (const auto& [key, value] : spec.validate(-1)) start[key] = value;
    }
    start["score"] = spec.score(start, start);
    history.push_back(start);
    save_weights(run, spec, best_weights, start);
    if (!options.quiet) std::fprintf(stderr, "%s before training: %s\n", name.c_str(), start.dump().c_str());
  }

  if (!options.quiet && epoch < spec.epochs)
    std::fprintf(stderr, "%s: %s\n", name.c_str(), run.precision_note().c_str());
  int64_t steps_this_call = 0;
  for (; epoch < spec.epochs; ++epoch) {
    const auto epoch_started = std::chrono::steady_clock::now();
    if (spec.phase(epoch) != phase) {
      phase = spec.phase(epoch);
      optimizer = spec.make_optimizer(phase);
    }
    const double lr = spec.learning_rate(epoch);
    set_learning_rate(*optimizer, lr);
    const std::string epoch_start = sampler_state(sampler);
    const std::vector<Crop> plan = spec.plan(sampler);
    const int64_t batch = std::min<int64_t>(spec.batch_size, int64_t(plan.size()));
    const int64_t steps = batch > 0 ? int64_t(plan.size()) / batch : 0;
    spec.set_modes(epoch);
    std::optional<Progress> progress;
    if (!options.quiet)
      progress.emplace(name + " " + std::to_string(epoch + 1) + "/" + std::to_string(spec.epochs), steps,
                       "step");
    for (int64_t s = first_step; s < steps; ++s) {
      LossTerms terms = optimizer_step(spec, *optimizer, plan, s * batch, batch, epoch);
      if (sums.empty())
        for (const auto& [key, value] : terms) sums.emplace_back(key, 0.0);
      for (size_t i = 0; i < terms.size(); ++i) sums[i].second += terms[i].second.item<double>();
      result.step_losses.push_back(terms.front().second.item<double>());
      ++steps_this_call;
      if (progress) progress->update(s + 1, running_summary(sums, s + 1));
      const bool stop = interrupt_flag().load() ||
                        (options.stop_after_steps >= 0 && steps_this_call >= options.stop_after_steps);
      if (stop && s + 1 < steps) {
        save(epoch, s + 1, epoch_start);
        result.interrupted = true;
        result.wall_seconds =
            std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
        if (progress) {
          progress->finish("interrupted");
          std::fprintf(stderr,
                       "%s: stopped at epoch %lld step %lld; checkpoint %s (continue with --resume)\n",
                       name.c_str(), (long long)epoch + 1, (long long)s + 1, checkpoint.c_str());
        }
        return result;
      }
    }
    if (progress) progress->finish(running_summary(sums, steps));
    first_step = 0;
    json record = {{"epoch", epoch + 1}, {"phase", phase}, {"lr", lr}, {"steps", steps}};
    for (const auto& [key, value] : sums)
      record["train_" + key] = value / double(std::max<int64_t>(1, steps));
    {
      torch::NoGradGuard no_grad;
      for (const auto& [key, value] : spec.validate(epoch)) record[key] = value;
    }
    record["seconds"] =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - epoch_started).count();
    if (spec.score) {
      const json* best = best_record(history);
      record["score"] = spec.score(record, history.front());
      if (!best || record["score"].get<double>() < (*best)["score"].get<double>())
        save_weights(run, spec, best_weights, record);
    }
    history.push_back(record);
    sums.clear();
    write_logs(dir, history);
    write_curves(dir, name, history);
    save(epoch + 1, 0, sampler_state(sampler));
    ++result.epochs_run;
    if (!options.quiet)
      std::fprintf(stderr, "%s epoch %lld: %s\n", name.c_str(), (long long)epoch + 1, record.dump().c_str());
    const bool stop = interrupt_flag().load() ||
                      (options.stop_after_steps >= 0 && steps_this_call >= options.stop_after_steps);
    if (stop && epoch + 1 < spec.epochs) {
      result.interrupted = true;
      break;
    }
  }
  json shipped = history.empty() ? json() : history.back();
  if (!result.interrupted) {
    if (const json* best = spec.score ? best_record(history) : nullptr) {
      // The best candidate's weights become the stage's (the starting weights when no epoch
      // beat them).
      shipped = *best;
      load_module_weights(best_weights, spec.saved);
      if (!options.quiet)
        std::fprintf(stderr, "%s: shipping the weights of epoch %lld (score %g)\n", name.c_str(),
                     (long long)shipped["epoch"].get<int64_t>(), shipped["score"].get<double>());
    }
    save_weights(run, spec, weights, shipped);
  }
  result.last_epoch = shipped;
  result.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return result;
}

// Before any work: a stage with a checkpoint continues only when asked to.
void check_can_start(const RunContext& run, Stage stage) {
  const std::string checkpoint = (fs::path(run.stage_dir(stage)) / kCheckpoint).string();
  std::error_code ec;
  if (fs::is_regular_file(checkpoint, ec) && !run.options().resume)
    fail(checkpoint, "exists: pass --resume to continue this run, or use a new --run folder");
}

}  // namespace detail

StageResult train_stage(Stage stage, const RunOptions& options) {
  detail::RunContext run(options);
  detail::check_can_start(run, stage);
  detail::StageSpec spec = detail::make_stage(run, stage);
  return detail::run_stage(run, spec);
}

StepTimes time_training_steps(Stage stage, const RunOptions& options, int64_t epoch, int64_t warmup,
                              int64_t steps) {
  detail::RunContext run(options);
  detail::StageSpec spec = detail::make_stage(run, stage);
  const uint64_t seed = detail::stage_seed(run, stage);
  std::mt19937_64 sampler(seed);
  torch::manual_seed(seed);
  auto optimizer = spec.make_optimizer(spec.phase(epoch));
  detail::set_learning_rate(*optimizer, spec.learning_rate(epoch));
  spec.set_modes(epoch);
  StepTimes out;
  out.precision = run.precision_note();
  std::vector<Crop> plan;
  int64_t next = 0;
  for (int64_t i = 0; i < warmup + steps; ++i) {
    if (plan.empty() || next + spec.batch_size > int64_t(plan.size())) {
      plan = spec.plan(sampler);  // the next epoch's draw
      next = 0;
    }
    const int64_t count = std::min<int64_t>(spec.batch_size, int64_t(plan.size()));
    const auto started = std::chrono::steady_clock::now();
    LossTerms terms = detail::optimizer_step(spec, *optimizer, plan, next, count, epoch);
    const double loss = terms.front().second.item<double>();
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    next += count;
    if (i < warmup) continue;
    out.seconds.push_back(seconds);
    out.losses.push_back(loss);
  }
  return out;
}

std::vector<StageResult> train_all(const RunOptions& options) {
  detail::RunContext run(options);
  std::vector<StageResult> results;
  // A stage left out of options.stages and not trained by this run keeps the init model's
  // weights; a finished one still reports itself.
  auto trains = [&](Stage stage) {
    return options.stages.empty() || run.stage_finished(stage) ||
           std::find(options.stages.begin(), options.stages.end(), stage) != options.stages.end();
  };
  for (Stage stage : all_stages()) {
    if (!trains(stage) && run.init_model().empty())
      fail("--stages", stage_name(stage) +
                           " is left out and this run has not trained it: its "
                           "weights must come from a model (--init MODEL.sage)");
    if (trains(stage)) detail::check_can_start(run, stage);
  }
  for (Stage stage : all_stages()) {
    if (!trains(stage)) continue;
    detail::StageSpec spec = detail::make_stage(run, stage);
    results.push_back(detail::run_stage(run, spec));
    if (results.back().interrupted) return results;
  }
  // The whole model: every stage's weights, loaded in training order.
  for (Stage stage : all_stages()) run.load_stage_weights(stage);
  io::ModelFile file;
  json document = run.document();
  document.erase("init_model");  // provenance, in meta below
  if (!trains(Stage::Refiner)) {
    // The init model's refiner ships, as that model ran it.
    const std::string init = io::load_model_file(run.init_model()).config_json;
    document["model"]["refiner"]["on_by_default"] =
        model::parse_model_config(init, run.init_model()).refiner.on_by_default;
  }
  for (const auto& r : results)
    if (r.stage == Stage::Refiner && r.last_epoch.value("epoch", -1) == 0) {
      // No epoch made the motion smoother at the allowed cost: the identity ships, off.
      document["model"]["refiner"]["on_by_default"] = false;
      if (!options.quiet)
        std::fprintf(stderr, "refiner: no epoch helped; model.sage runs without it by default\n");
    }
  file.config_json = document.dump();
  json stages = json::object();
  for (const auto& r : results)
    stages[stage_name(r.stage)] = {{"seconds", r.wall_seconds}, {"last_epoch", r.last_epoch}};
  const MotionSet& train = run.train_set();
  int64_t frames = 0;
  for (int64_t f : train.frames) frames += f;
  // The body the tracker and the exports place predictions on: the mean training skeleton.
  const torch::Tensor mean_offsets = train.offsets.mean(0).to(torch::kCPU, torch::kDouble);
  json offsets = json::array();
  for (int64_t j = 0; j < mean_offsets.size(0); ++j)
    offsets.push_back({mean_offsets[j][0].item<double>(), mean_offsets[j][1].item<double>(),
                       mean_offsets[j][2].item<double>()});
  json meta = {{"source", "sage train all"},
               {"skeleton_parents", train.parents},
               {"skeleton_offsets", offsets},
               {"training_data",
                {{"dir", options.data_dir},
                 {"sequences", train.size() - train.copies()},
                 {"bent_copies", train.bent_copies},
                 {"mirrored_copies", train.mirrored_copies},
                 {"reversed_copies", train.reversed_copies},
                 {"speed_copies", train.speed_copies},
                 {"frames", frames}}},
               {"license", options.data_note},
               {"stages", stages}};
  if (!run.init_model().empty()) meta["initialised_from"] = run.init_model();
  file.meta_json = meta.dump();
  for (const auto& [key, tensor] : model::named_state(*run.model()))
    file.tensors.emplace_back(key, tensor.detach().cpu());
  const json references = detail::reference_metrics(run);
  write_file_atomic((fs::path(options.run_dir) / "metrics.json").string(), references.dump(2) + "\n");
  if (references.contains("model")) {
    meta["validation_metrics"] = references["model"];
    file.meta_json = meta.dump();
  }
  io::save_model_file((fs::path(options.run_dir) / "model.sage").string(), file, options.half_precision);
  return results;
}

}  // namespace sage::train
