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
#include "dist/group.h"
#include "engine/backend.h"
#include "core/progress.h"
#include "model/batch_shard.h"
#include "model/torch_runtime.h"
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
// differ from the file's keeps its fresh initialisation (reported) instead of failing; a module
// in `kept_fresh` keeps it whatever the file holds.
void load_module_weights(const std::string& path, const NamedModules& modules,
                         const std::set<std::string>& may_start_fresh = {},
                         const std::set<std::string>& kept_fresh = {}) {
  io::ModelFile file = io::load_model_file(path);
  std::map<std::string, model::NamedTensors> by_module;
  for (auto& [name, tensor] : file.tensors) {
    const auto dot = name.find('.');
    if (dot == std::string::npos) fail(path, "tensor '" + name + "' names no module");
    if (!kept_fresh.count(name.substr(0, dot)))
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
      json preset = engine::load_preset_document(options.config);
      if (preset["model"] != doc["model"])
        fail(config_path, "this run was made with another model configuration than --config " +
                              options.config + "; use a new --run folder");
    }
    return doc;
  }
  return engine::load_preset_document(options.config.empty() ? "sage" : options.config);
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
  if (!options.fresh.empty()) {
    if (init_model_.empty()) fail("--fresh", "needs --init: without it every network starts fresh");
    std::vector<std::string> names;
    for (Stage stage : options.fresh) names.push_back(stage_name(stage));
    if (document_.contains("fresh_stages") && document_["fresh_stages"] != json(names))
      fail("--fresh",
           "this run started fresh " + document_["fresh_stages"].dump() + "; use a new --run folder");
    document_["fresh_stages"] = names;
  }
  const std::string where = config_path;
  json train = train_config_to_json(train_config_from_json(document_.value("train", json::object()), where));
  train = apply_overrides(train, options.overrides);
  if (options.seed) train["seed"] = *options.seed;
  config_ = train_config_from_json(train, "--set");
  document_["train"] = train_config_to_json(config_);
  model_config_ = engine::parse_model_config(document_.dump(), where);
  if (options.group) {
    // The run's document and what else of the command every rank must share.
    json checked = document_;
    std::vector<std::string> stages;
    for (Stage stage : options.stages) stages.push_back(stage_name(stage));
    checked["command"] = {{"--run", fs::absolute(options.run_dir).lexically_normal().string()},
                          {"--data", fs::absolute(options.data_dir).lexically_normal().string()},
                          {"--device", device_.type() == torch::kCUDA ? "cuda" : "cpu"},
                          {"--resume", options.resume},
                          {"--stop-after-steps", options.stop_after_steps},
                          {"stages", stages}};
    options.group->require_same("configuration", checked);
  }
  if (writes_files()) write_file_atomic(config_path, document_.dump(2) + "\n");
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
    std::set<std::string> fresh;
    for (const auto& name : document_.value("fresh_stages", std::vector<std::string>{}))
      fresh.insert(stage_module(parse_stage(name, config_path + ": fresh_stages")));
    for (const auto& name : fresh) {
      if (!trained.count(name))
        fail("--fresh",
             "the " + name + " would keep no weights: name only stages this call trains (--stages)");
      std::fprintf(stderr, "%s: starts from a fresh initialisation, not %s's\n", name.c_str(),
                   init_model_.c_str());
    }
    load_module_weights(init_model_, modules, trained, fresh);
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

bool RunContext::writes_files() const { return !options_.group || options_.group->leads(); }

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

// The settings key of a stage ("vqvae", "diffusion_upper", ...), for errors.
std::string stage_settings(Stage stage) {
  switch (stage) {
    case Stage::VqvaeUpper:
    case Stage::VqvaeLower: return "vqvae";
    default: return stage_module(stage);
  }
}

}  // namespace

std::pair<int64_t, int64_t> shard_of(int64_t count, int rank, int ranks) {
  const int64_t base = count / ranks, extra = count % ranks;
  return {rank * base + std::min<int64_t>(rank, extra), base + (rank < extra ? 1 : 0)};
}

std::pair<int, int> rank_of(const RunContext& run) {
  const dist::Group* group = run.options().group.get();
  return group ? std::pair<int, int>{group->rank(), group->size()} : std::pair<int, int>{0, 1};
}

Values sum_over_ranks(RunContext& run, const Values& sums, const std::string& where) {
  dist::Group* group = run.options().group.get();
  if (!group || group->size() == 1) return sums;
  // Rank 0's names: it has a share whenever any rank has one.
  std::string names;
  if (group->leads())
    for (const auto& [key, value] : sums) names += key + "\n";
  const auto on_device = torch::TensorOptions().device(run.device());
  torch::Tensor length = torch::full({1}, int64_t(names.size()), on_device.dtype(torch::kLong));
  group->broadcast({length}, where + " (names)");
  torch::Tensor bytes = torch::zeros({length.item<int64_t>()}, torch::kUInt8);
  std::copy(names.begin(), names.end(), bytes.data_ptr<uint8_t>());
  bytes = bytes.to(run.device());
  if (bytes.numel() > 0) group->broadcast({bytes}, where + " (names)");
  bytes = bytes.cpu();
  names.assign(reinterpret_cast<const char*>(bytes.data_ptr<uint8_t>()), size_t(bytes.numel()));
  Values out;
  for (size_t start = 0, end; (end = names.find('\n', start)) != std::string::npos; start = end + 1)
    out.emplace_back(names.substr(start, end - start), 0.0);
  if (out.empty()) return out;
  if (!sums.empty() && sums.size() != out.size())
    fail(where, "rank " + std::to_string(group->rank()) + " has " + std::to_string(sums.size()) +
                    " figures, rank 0 " + std::to_string(out.size()));
  std::vector<double> values(out.size(), 0.0);
  for (size_t i = 0; i < sums.size(); ++i) values[i] = sums[i].second;
  torch::Tensor reduced = torch::tensor(values, torch::kDouble).to(run.device());
  group->all_reduce_sum({reduced}, where);
  reduced = reduced.cpu();
  for (size_t i = 0; i < out.size(); ++i) out[i].second = reduced[int64_t(i)].item<double>();
  return out;
}

namespace {

// One optimizer step on crops [begin, begin + count) of `plan`; the step's loss terms. In a
// data-parallel run each rank takes its shard of them: its loss weighted by its share of the
// batch, the gradients and the terms summed over the ranks, every rank then steps as one process
// would on the whole batch. `stop`: in, whether this process wants to stop after the step; out,
// whether any rank does.
LossTerms optimizer_step(RunContext& run, StageSpec& spec, torch::optim::Optimizer& optimizer,
                         const std::vector<Crop>& plan, int64_t begin, int64_t count, int64_t epoch,
                         bool& stop) {
  const int64_t step = begin / std::max<int64_t>(1, count);
  const std::string where = std::string(stage_name(spec.stage)) + " epoch " + std::to_string(epoch + 1) +
                            " step " + std::to_string(step + 1);
  // A non-finite loss would turn every weight NaN: stop before the step, while the checkpoint
  // still holds the last good weights.
  auto require_finite = [&](double loss) {
    if (!std::isfinite(loss))
      fail(where, std::string("the loss is ") + (std::isnan(loss) ? "NaN" : "infinite") +
                      ": training stopped before this step changed the weights; the stage's checkpoint "
                      "holds the last epoch's (check the data, then continue with --resume)");
  };
  dist::Group* group = run.options().group.get();
  if (!group || group->size() == 1) {
    LossTerms terms = spec.step(plan, StepBatch{begin, count, 0, count}, epoch);
    require_finite(terms.front().second.item<double>());
    optimizer.zero_grad();
    terms.front().second.backward();
    optimizer.step();
    return terms;
  }
  const int ranks = group->size(), rank = group->rank();
  if (count < ranks)
    fail("train." + stage_settings(spec.stage) + ".batch_size",
         std::to_string(count) + " crops per step cannot be shared by " + std::to_string(ranks) +
             " ranks: use a batch of at least WORLD_SIZE");
  // Every rank draws from the stage's generator as one process does, the whole batch's draws of
  // which it keeps its rows, and the VQ-VAEs' batch statistics gather every rank's rows
  // (model/batch_shard.h): the ranks' generators and weights stay in step with one process's
  // (rank 0 checkpoints its generator).
  const auto [offset, local] = shard_of(count, rank, ranks);
  const double share = double(local) / double(count);
  LossTerms terms;
  {
    model::BatchShardScope shard(
        {offset, local, count, [&, offset = offset, local = local](const torch::Tensor& x) {
           const int64_t k = x.size(0) / local;
           return group->gather_rows(x, offset * k, count * k, where + " (batch statistics)");
         }});
    terms = spec.step(plan, StepBatch{begin, count, offset, local}, epoch);
    optimizer.zero_grad();
    (terms.front().second * share).backward();
  }
  std::vector<torch::Tensor> reduced;
  for (auto& param_group : optimizer.param_groups())
    for (auto& param : param_group.params())
      if (param.grad().defined()) reduced.push_back(param.grad());
  std::vector<double> figures;
  for (const auto& [key, value] : terms) figures.push_back(value.item<double>() * share);
  figures.push_back(stop ? 1.0 : 0.0);
  // On the run's device: NCCL reduces CUDA tensors only.
  const torch::Tensor sums = torch::tensor(figures, torch::kDouble).to(run.device());
  reduced.push_back(sums);
  group->all_reduce_sum(reduced, where);
  for (size_t i = 0; i < terms.size(); ++i) terms[i].second = sums[int64_t(i)];
  stop = sums[int64_t(terms.size())].item<double>() > 0;
  require_finite(sums[0].item<double>());
  optimizer.step();
  return terms;
}

// Whether any rank wants to stop (every rank calls it at the same point).
bool any_rank(RunContext& run, bool mine, const std::string& where) {
  dist::Group* group = run.options().group.get();
  if (!group || group->size() == 1) return mine;
  const torch::Tensor flag = torch::full({1}, mine ? 1.0 : 0.0, torch::kDouble).to(run.device());
  group->all_reduce_sum({flag}, where);
  return flag.item<double>() > 0;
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

// One stage's loop as it runs: resume (or start), one epoch after another, then keep the best
// (or the last) weights. What the checkpoint holds lives here.
class StageLoop {
 public:
  StageLoop(RunContext& run, StageSpec& spec)
      : run_(run),
        spec_(spec),
        options_(run.options()),
        name_(stage_name(spec.stage)),
        dir_(run.stage_dir(spec.stage)),
        checkpoint_((fs::path(dir_) / kCheckpoint).string()),
        weights_((fs::path(dir_) / kWeights).string()),
        best_weights_((fs::path(dir_) / kBestWeights).string()),
        started_(std::chrono::steady_clock::now()) {
    result_.stage = spec.stage;
  }

  StageResult run() {
    if (!resume()) return result_;
    validate_start();
    if (!options_.quiet && epoch_ < spec_.epochs)
      std::fprintf(stderr, "%s: %s\n", name_.c_str(), run_.precision_note().c_str());
    for (; epoch_ < spec_.epochs; ++epoch_) {
      if (!run_epoch()) return result_;  // stopped mid-epoch
      if (result_.interrupted) break;
    }
    json shipped = history_.empty() ? json() : history_.back();
    if (!result_.interrupted && run_.writes_files()) shipped = keep_the_best();
    result_.last_epoch = shipped;
    result_.wall_seconds = seconds_since(started_);
    return result_;
  }

 private:
  static double seconds_since(std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
  }

  // Where the stage's checkpoint left it, else its start; every rank from rank 0's weights.
  // False when the stage is already done.
  bool resume() {
    fs::create_directories(dir_);
    if (run_.writes_files()) {
      remove_stale_temporaries(dir_);  // a checkpoint half-written when a run was killed
      remove_stale_temporaries(options_.run_dir);
    }
    std::error_code ec;
    const uint64_t seed = stage_seed(run_, spec_.stage);
    sampler_.seed(seed);
    torch::manual_seed(seed);
    phase_ = spec_.phase(0);
    if (fs::is_regular_file(checkpoint_, ec)) {
      json info = read_checkpoint_info(checkpoint_);
      phase_ = info.at("phase").get<int>();
      optimizer_ = spec_.make_optimizer(phase_);
      load_checkpoint(checkpoint_, spec_.saved, *optimizer_, run_.device());
      epoch_ = info.at("epoch").get<int64_t>();
      first_step_ = info.at("step").get<int64_t>();
      restore_sampler(sampler_, info.at("sampler").get<std::string>());
      for (const auto& item : info.at("sums"))
        sums_.emplace_back(item[0].get<std::string>(), item[1].get<double>());
      history_ = info.at("history");
      if (epoch_ >= spec_.epochs && fs::is_regular_file(weights_, ec)) {
        result_.already_done = true;
        const json* best = spec_.score ? best_record(history_) : nullptr;
        if (best)
          result_.last_epoch = *best;
        else if (!history_.empty())
          result_.last_epoch = history_.back();
        if (!options_.quiet)
          std::fprintf(stderr, "%s: already trained (%s)\n", name_.c_str(), weights_.c_str());
        return false;
      }
      if (!options_.quiet)
        std::fprintf(stderr, "%s: resuming at epoch %lld step %lld\n", name_.c_str(), (long long)epoch_ + 1,
                     (long long)first_step_);
    } else {
      optimizer_ = spec_.make_optimizer(phase_);
    }
    if (dist::Group* group = options_.group.get(); group && group->size() > 1) {
      std::vector<torch::Tensor> state;
      for (const auto& param : run_.model()->parameters()) state.push_back(param);
      for (const auto& buffer : run_.model()->buffers()) state.push_back(buffer);
      group->broadcast(state, name_ + " start (rank 0's weights)");
    }
    return true;
  }

  void save(int64_t at_epoch, int64_t at_step, const std::string& epoch_start) {
    if (!run_.writes_files()) return;
    json sums_json = json::array();
    for (const auto& [key, value] : sums_) sums_json.push_back({key, value});
    save_checkpoint(checkpoint_, spec_.saved, *optimizer_, run_.device(),
                    {{"stage", name_},
                     {"epoch", at_epoch},
                     {"step", at_step},
                     {"phase", phase_},
                     {"sampler", epoch_start},
                     {"sums", sums_json},
                     {"history", history_}});
  }

  // Best-epoch selection: the starting weights are the first candidate.
  void validate_start() {
    if (!spec_.score || !history_.empty()) return;
    json start = {{"epoch", 0}, {"phase", phase_}, {"lr", 0.0}, {"steps", 0}};
    {
      torch::NoGradGuard no_grad;
      for (const auto& [key, value] : spec_.validate(-1)) start[key] = value;
    }
    start["score"] = spec_.score(start, start);
    history_.push_back(start);
    if (run_.writes_files()) save_weights(run_, spec_, best_weights_, start);
    if (!options_.quiet)
      std::fprintf(stderr, "%s before training: %s\n", name_.c_str(), start.dump().c_str());
  }

  bool stop_requested() const {
    return interrupt_flag().load() ||
           (options_.stop_after_steps >= 0 && steps_this_call_ >= options_.stop_after_steps);
  }

  // Epoch `epoch_` from step `first_step_`: its steps, validation, logs and checkpoint. False when
  // it stopped mid-epoch (checkpoint saved); result_.interrupted when it stopped at its end.
  bool run_epoch() {
    const auto epoch_started = std::chrono::steady_clock::now();
    if (spec_.phase(epoch_) != phase_) {
      phase_ = spec_.phase(epoch_);
      optimizer_ = spec_.make_optimizer(phase_);
    }
    const double lr = spec_.learning_rate(epoch_);
    set_learning_rate(*optimizer_, lr);
    const std::string epoch_start = sampler_state(sampler_);
    const std::vector<Crop> plan = spec_.plan(sampler_);
    const int64_t batch = std::min<int64_t>(spec_.batch_size, int64_t(plan.size()));
    const int64_t steps = batch > 0 ? int64_t(plan.size()) / batch : 0;
    spec_.set_modes(epoch_);
    std::optional<Progress> progress;
    if (!options_.quiet)
      progress.emplace(name_ + " " + std::to_string(epoch_ + 1) + "/" + std::to_string(spec_.epochs), steps,
                       "step");
    for (int64_t s = first_step_; s < steps; ++s) {
      ++steps_this_call_;
      bool stop = stop_requested();
      LossTerms terms = optimizer_step(run_, spec_, *optimizer_, plan, s * batch, batch, epoch_, stop);
      // One process also heeds a Ctrl-C that came during the step; ranks decided before it.
      if (!options_.group) stop = stop_requested();
      if (sums_.empty())
        for (const auto& [key, value] : terms) sums_.emplace_back(key, 0.0);
      for (size_t i = 0; i < terms.size(); ++i) sums_[i].second += terms[i].second.item<double>();
      result_.step_losses.push_back(terms.front().second.item<double>());
      if (progress) progress->update(s + 1, running_summary(sums_, s + 1));
      if (stop && s + 1 < steps) {
        save(epoch_, s + 1, epoch_start);
        result_.interrupted = true;
        result_.wall_seconds = seconds_since(started_);
        if (progress) {
          progress->finish("interrupted");
          std::fprintf(stderr,
                       "%s: stopped at epoch %lld step %lld; checkpoint %s (continue with --resume)\n",
                       name_.c_str(), (long long)epoch_ + 1, (long long)s + 1, checkpoint_.c_str());
        }
        return false;
      }
    }
    if (progress) progress->finish(running_summary(sums_, steps));
    first_step_ = 0;
    json record = {{"epoch", epoch_ + 1}, {"phase", phase_}, {"lr", lr}, {"steps", steps}};
    for (const auto& [key, value] : sums_)
      record["train_" + key] = value / double(std::max<int64_t>(1, steps));
    {
      // Every rank validates its share; each gets the figures of the whole.
      torch::NoGradGuard no_grad;
      for (const auto& [key, value] : spec_.validate(epoch_)) record[key] = value;
    }
    record["seconds"] = seconds_since(epoch_started);
    if (spec_.score) {
      const json* best = best_record(history_);
      record["score"] = spec_.score(record, history_.front());
      if (run_.writes_files() && (!best || record["score"].get<double>() < (*best)["score"].get<double>()))
        save_weights(run_, spec_, best_weights_, record);
    }
    history_.push_back(record);
    sums_.clear();
    if (run_.writes_files()) {
      write_logs(dir_, history_);
      write_curves(dir_, name_, history_);
    }
    save(epoch_ + 1, 0, sampler_state(sampler_));
    ++result_.epochs_run;
    if (!options_.quiet)
      std::fprintf(stderr, "%s epoch %lld: %s\n", name_.c_str(), (long long)epoch_ + 1,
                   record.dump().c_str());
    // The ranks decide together.
    const bool stop =
        any_rank(run_, stop_requested(), name_ + " epoch " + std::to_string(epoch_ + 1) + " end");
    if (stop && epoch_ + 1 < spec_.epochs) result_.interrupted = true;
    return true;
  }

  // The stage's weights.sage: the best candidate's weights where the stage selects (the
  // starting weights when no epoch beat them), else the last epoch's. Its history record.
  json keep_the_best() {
    json shipped = history_.empty() ? json() : history_.back();
    if (const json* best = spec_.score ? best_record(history_) : nullptr) {
      shipped = *best;
      load_module_weights(best_weights_, spec_.saved);
      if (!options_.quiet)
        std::fprintf(stderr, "%s: shipping the weights of epoch %lld (score %g)\n", name_.c_str(),
                     (long long)shipped["epoch"].get<int64_t>(), shipped["score"].get<double>());
    }
    save_weights(run_, spec_, weights_, shipped);
    return shipped;
  }

  RunContext& run_;
  StageSpec& spec_;
  const RunOptions& options_;
  const std::string name_, dir_, checkpoint_, weights_, best_weights_;
  const std::chrono::steady_clock::time_point started_;
  StageResult result_;
  std::mt19937_64 sampler_;
  int64_t epoch_ = 0, first_step_ = 0, steps_this_call_ = 0;
  int phase_ = 0;
  std::vector<std::pair<std::string, double>> sums_;
  json history_ = json::array();
  std::unique_ptr<torch::optim::AdamW> optimizer_;
};

}  // namespace

StageResult run_stage(RunContext& run, StageSpec& spec) {
  StageResult result = StageLoop(run, spec).run();
  // The next stage reads this one's weights on every rank: wait until rank 0 wrote them.
  if (dist::Group* group = run.options().group.get()) group->barrier(stage_name(spec.stage) + " end");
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
    const double reduced_before = options.group ? options.group->reduce_seconds() : 0.0;
    bool stop = false;
    LossTerms terms = detail::optimizer_step(run, spec, *optimizer, plan, next, count, epoch, stop);
    const double loss = terms.front().second.item<double>();
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    next += count;
    if (i < warmup) continue;
    out.seconds.push_back(seconds);
    out.losses.push_back(loss);
    if (options.group) out.reduce_seconds += options.group->reduce_seconds() - reduced_before;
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
  if (!run.writes_files()) return results;  // rank 0 writes the model
  // The whole model: every stage's weights, loaded in training order.
  for (Stage stage : all_stages()) run.load_stage_weights(stage);
  io::ModelFile file;
  json document = run.document();
  document.erase("init_model");  // provenance, in meta below
  if (!trains(Stage::Refiner)) {
    // The init model's refiner ships, as that model ran it.
    const std::string init = io::load_model_file(run.init_model()).config_json;
    document["model"]["refiner"]["on_by_default"] =
        engine::parse_model_config(init, run.init_model()).refiner.on_by_default;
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
