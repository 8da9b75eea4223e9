#include "engine/config.h"

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <set>

#include "core/files.h"
#include "core/json_fields.h"
#include "core/limits.h"
#include "sage/error.h"

namespace sage::engine {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

// One list of fields per struct serves both directions of the JSON conversion.
template <class Visit>
void visit_fields(VqvaeConfig& c, Visit&& v) {
  v("width", c.width);
  v("heads", c.heads);
  v("encoder_layers", c.encoder_layers);
  v("decoder_layers", c.decoder_layers);
  v("mlp_ratio", c.mlp_ratio);
  v("latent_dim", c.latent_dim);
  v("codebooks", c.codebooks);
  v("codebook_size", c.codebook_size);
  v("beta", c.beta);
  v("encoder_dropout", c.encoder_dropout);
  v("decoder_dropout", c.decoder_dropout);
  v("block_dropout", c.block_dropout);
  v("max_length", c.max_length);
  v("usage_decay", c.usage_decay);
  v("contrastive_codebooks", c.contrastive_codebooks);
  v("contrastive_temperature", c.contrastive_temperature);
}

template <class Visit>
void visit_fields(DiffusionConfig& c, Visit&& v) {
  v("width", c.width);
  v("heads", c.heads);
  v("upper_layers", c.upper_layers);
  v("lower_layers", c.lower_layers);
  v("mlp_ratio", c.mlp_ratio);
  v("timestep_frequencies", c.timestep_frequencies);
  v("condition_rows", c.condition_rows);
  v("condition_mask_rows", c.condition_mask_rows);
  v("condition_mask_value", c.condition_mask_value);
  v("train_steps", c.train_steps);
  v("beta_schedule", c.beta_schedule);
  v("beta_start", c.beta_start);
  v("beta_end", c.beta_end);
  v("inference_steps", c.inference_steps);
  v("eta", c.eta);
  v("init_noise_sigma", c.init_noise_sigma);
}

template <class Visit>
void visit_fields(DecoderConfig& c, Visit&& v) {
  v("width", c.width);
  v("heads", c.heads);
  v("layers", c.layers);
  v("mlp_ratio", c.mlp_ratio);
  v("condition_dim", c.condition_dim);
  v("condition_rows", c.condition_rows);
  v("input_dropout", c.input_dropout);
  v("block_dropout", c.block_dropout);
  v("max_length", c.max_length);
}

template <class Visit>
void visit_fields(RefinerConfig& c, Visit&& v) {
  v("hidden", c.hidden);
  v("layers", c.layers);
  v("on_by_default", c.on_by_default);
}

template <class Visit>
void visit_fields(SmoothingConfig& c, Visit&& v) {
  v("joint_weights", c.joint_weights);
}

template <class Visit>
void visit_fields(ModelConfig& c, Visit&& v) {
  v("window", c.window);
  v("joints", c.joints);
  v("sparse_joints", c.sparse_joints);
  v("sparse_features", c.sparse_features);
  v("upper_joints", c.upper_joints);
  v("lower_joints", c.lower_joints);
  v("vqvae", c.vqvae);
  v("diffusion", c.diffusion);
  v("decoder", c.decoder);
  v("refiner", c.refiner);
  v("smoothing", c.smoothing);
}

template <class T>
constexpr bool is_section = std::is_same_v<T, VqvaeConfig> || std::is_same_v<T, DiffusionConfig> ||
                            std::is_same_v<T, DecoderConfig> || std::is_same_v<T, RefinerConfig> ||
                            std::is_same_v<T, SmoothingConfig>;

template <class Config>
json section_to_json(Config& config) {
  json out = json::object();
  visit_fields(config, [&](const char* key, auto& value) {
    using T = std::decay_t<decltype(value)>;
    if constexpr (is_section<T>) {
      out[key] = section_to_json(value);
    } else {
      out[key] = value;
    }
  });
  return out;
}

template <class Config>
void section_from_json(const json& in, Config& config, const std::string& where, const std::string& path) {
  json_fields::require_object(in, where, path);
  std::set<std::string> known;
  visit_fields(config, [&](const char* key, auto& value) {
    known.insert(key);
    auto it = in.find(key);
    if (it == in.end()) return;
    const std::string field = path + "." + key;
    if constexpr (is_section<std::decay_t<decltype(value)>>) {
      section_from_json(*it, value, where, field);
    } else {
      json_fields::read(*it, where, field, value);
    }
  });
  json_fields::reject_unknown(in, known, where, path + ".");
}

void require(bool ok, const std::string& where, const std::string& what) {
  if (!ok) fail(where, what);
}

fs::path executable_dir() {
  std::error_code ec;
  fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  return ec ? fs::path() : exe.parent_path();
}

}  // namespace

void ModelConfig::override_inference_steps(int64_t steps, const std::string& where) {
  if (steps <= 0) return;
  diffusion.inference_steps = steps;
  validate(where);
}

void ModelConfig::validate(const std::string& where) const {
  require(window >= 2 && window % 2 == 0, where, "model.window: expected an even number >= 2");
  require(joints >= 1, where, "model.joints: expected >= 1");
  require(sparse_features == 18, where, "model.sparse_features: the networks expect 18");
  require(!sparse_joints.empty(), where, "model.sparse_joints: expected at least one joint");
  for (const auto* part : {&upper_joints, &lower_joints}) {
    require(!part->empty(), where, "model.upper_joints/lower_joints: expected joints");
    for (int64_t j : *part)
      require(j >= 0 && j < joints, where, "model.upper_joints/lower_joints: joint index out of range");
  }
  const auto& v = vqvae;
  require(v.width > 0 && v.heads > 0 && v.width % v.heads == 0, where,
          "model.vqvae: width must be a positive multiple of heads");
  require(v.encoder_layers >= 1 && v.decoder_layers >= 1 && v.mlp_ratio >= 1, where,
          "model.vqvae: layers and mlp_ratio must be >= 1");
  require(v.codebooks >= 1 && v.latent_dim % v.codebooks == 0, where,
          "model.vqvae.latent_dim: expected a multiple of codebooks");
  require(v.codebook_size >= 1, where, "model.vqvae.codebook_size: expected >= 1");
  require(v.contrastive_codebooks >= 0 && v.contrastive_codebooks <= v.codebooks, where,
          "model.vqvae.contrastive_codebooks: expected 0..codebooks");
  require(v.max_length >= window, where, "model.vqvae.max_length: expected >= window");
  const auto& d = diffusion;
  require(d.width > 0 && d.heads > 0 && d.width % d.heads == 0, where,
          "model.diffusion: width must be a positive multiple of heads");
  require(d.upper_layers >= 1 && d.lower_layers >= 1 && d.mlp_ratio >= 1, where,
          "model.diffusion: layers and mlp_ratio must be >= 1");
  require(d.timestep_frequencies >= 2 && d.timestep_frequencies % 2 == 0, where,
          "model.diffusion.timestep_frequencies: expected an even number >= 2");
  require(d.condition_rows >= 1 && d.condition_mask_rows >= 0, where,
          "model.diffusion.condition_rows/condition_mask_rows: expected >= 1 / >= 0");
  require(d.train_steps >= 1 && d.inference_steps >= 1 && d.inference_steps <= d.train_steps, where,
          "model.diffusion: expected 1 <= inference_steps <= train_steps");
  require(d.beta_schedule == "squaredcos_cap_v2" || d.beta_schedule == "linear" ||
              d.beta_schedule == "scaled_linear",
          where, "model.diffusion.beta_schedule: expected squaredcos_cap_v2, linear or scaled_linear");
  require(d.inference_steps <= kMaxInferenceSteps, where,
          "model.diffusion.inference_steps: " + std::to_string(d.inference_steps) +
              " is beyond the limit of " + std::to_string(kMaxInferenceSteps) +
              " (the paper samples with 5)");
  require(d.beta_start > 0 && d.beta_start <= d.beta_end && d.beta_end < 1, where,
          "model.diffusion: expected 0 < beta_start <= beta_end < 1");
  require(d.eta >= 0 && d.eta <= 1, where,
          "model.diffusion.eta: expected a value in [0, 1] (0: DDIM, 1: DDPM's noise), got " +
              format_number(d.eta));
  require(d.init_noise_sigma >= 0 && d.init_noise_sigma <= kMaxInitNoiseSigma, where,
          "model.diffusion.init_noise_sigma: expected a value in [0, " + format_number(kMaxInitNoiseSigma) +
              "] (the paper samples with 0.01), got " + format_number(d.init_noise_sigma));
  const auto& c = decoder;
  require(c.width > 0 && c.heads > 0 && c.width % c.heads == 0, where,
          "model.decoder: width must be a positive multiple of heads");
  require(c.layers >= 1 && c.mlp_ratio >= 1 && c.condition_dim >= 1 && c.condition_rows >= 1, where,
          "model.decoder: sizes must be >= 1");
  require(c.max_length >= window, where, "model.decoder.max_length: expected >= window");
  require(refiner.hidden >= 1 && refiner.layers >= 1, where, "model.refiner: sizes must be >= 1");
  const auto& weights = smoothing.joint_weights;
  require(weights.empty() || int64_t(weights.size()) == joints, where,
          "model.smoothing.joint_weights: expected " + std::to_string(joints) +
              " weights (one per joint) or none, got " + std::to_string(weights.size()));
  for (size_t j = 0; j < weights.size(); ++j)
    require(weights[j] > 0 && weights[j] <= 1, where,
            "model.smoothing.joint_weights[" + std::to_string(j) + "]: expected a weight in (0, 1], got " +
                std::to_string(weights[j]));

  // Limits no real model reaches (the released one: widths <= 512, 12 layers, 1000 steps), so
  // that a hostile configuration fails here, before any buffer is sized by it.
  auto at_most = [&](int64_t value, int64_t limit, const char* field) {
    require(value <= limit, where,
            std::string(field) + ": " + std::to_string(value) + " is beyond the limit of " +
                std::to_string(limit));
  };
  at_most(window, 4096, "model.window");
  at_most(joints, 1024, "model.joints");
  at_most(int64_t(sparse_joints.size()), 64, "model.sparse_joints");
  for (int64_t width : {v.width, v.latent_dim, d.width, c.width, c.condition_dim, refiner.hidden})
    at_most(width, 16384,
            "model widths (vqvae.width, latent_dim, diffusion.width, decoder.width, "
            "condition_dim, refiner.hidden)");
  for (int64_t layers :
       {v.encoder_layers, v.decoder_layers, d.upper_layers, d.lower_layers, c.layers, refiner.layers})
    at_most(layers, 256, "model layers");
  for (int64_t ratio : {v.mlp_ratio, d.mlp_ratio, c.mlp_ratio}) at_most(ratio, 64, "model mlp_ratio");
  at_most(v.codebook_size, 1 << 20, "model.vqvae.codebook_size");
  at_most(std::max(v.max_length, c.max_length), 1 << 20, "model max_length");
  at_most(d.timestep_frequencies, 65536, "model.diffusion.timestep_frequencies");
  at_most(std::max(d.condition_rows, c.condition_rows), 4096, "model condition_rows");
  at_most(d.train_steps, 100000, "model.diffusion.train_steps");
}

nlohmann::json model_config_to_json(const ModelConfig& config) {
  ModelConfig copy = config;
  return section_to_json(copy);
}

ModelConfig model_config_from_json(const nlohmann::json& model, const std::string& where) {
  ModelConfig config;
  section_from_json(model, config, where, "model");
  config.validate(where);
  return config;
}

ModelConfig parse_model_config(const std::string& json_text, const std::string& where) {
  json doc;
  try {
    doc = json::parse(json_text);
  } catch (const json::exception& e) {
    fail(where, std::string("invalid JSON: ") + e.what());
  }
  if (!doc.is_object()) fail(where, "expected a JSON object");
  if (!doc.contains("model")) return model_config_from_json(doc, where);
  ModelConfig config = model_config_from_json(doc["model"], where);
  if (doc.contains("name")) json_fields::read(doc["name"], where, "name", config.name);
  if (doc.contains("description"))
    json_fields::read(doc["description"], where, "description", config.description);
  return config;
}

std::string model_config_document(const ModelConfig& config) {
  json doc = json::object();
  doc["name"] = config.name;
  doc["description"] = config.description;
  doc["model"] = model_config_to_json(config);
  return doc.dump(2);
}

std::string find_preset(const std::string& name_or_path) {
  std::error_code ec;
  // A bare name ("sage") is a preset even where a file of that name exists (the executable).
  const bool bare_name =
      name_or_path.find('/') == std::string::npos && fs::path(name_or_path).extension() != ".json";
  if (!bare_name && fs::is_regular_file(name_or_path, ec)) return name_or_path;
  if (fs::is_directory(name_or_path, ec))
    fail(name_or_path,
         "is a folder; expected a preset name (sage, sage-small, sage-small-fast) or a preset .json "
         "file (the folder of a run is --run)");
  std::vector<fs::path> dirs;
  if (const char* env = std::getenv("SAGE_CONFIG_DIR")) dirs.emplace_back(env);
  fs::path exe = executable_dir();
  if (!exe.empty()) dirs.push_back(exe / ".." / "share" / "sage" / "configs");
  // This file lives in <source>/src/model/, so the source tree's presets are two levels up.
  dirs.push_back(fs::path(__FILE__).parent_path() / ".." / ".." / "configs");
  std::string tried;
  for (const auto& dir : dirs) {
    fs::path candidate = dir / (name_or_path + ".json");
    if (fs::is_regular_file(candidate, ec)) return candidate.lexically_normal().string();
    tried += (tried.empty() ? "" : ", ") + dir.lexically_normal().string();
  }
  fail(name_or_path, "no such file and no preset of that name (looked in " + tried + ")");
}

nlohmann::json load_preset_document(const std::string& name_or_path) {
  std::string path = find_preset(name_or_path);
  json doc;
  try {
    doc = json::parse(read_file(path));
  } catch (const json::exception& e) {
    fail(path, std::string("invalid JSON: ") + e.what());
  }
  if (!doc.is_object() || !doc.contains("model"))
    fail(path, "expected a preset: a JSON object with a \"model\" object");
  return doc;
}

ModelConfig load_model_config(const std::string& name_or_path) {
  std::string path = find_preset(name_or_path);
  return parse_model_config(read_file(path), path);
}

}  // namespace sage::engine
