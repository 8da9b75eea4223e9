#include "train/train_config.h"

#include <cmath>
#include <set>

#include "core/json_fields.h"
#include "sage/error.h"

namespace sage::train {

using json = nlohmann::json;

double OptimizerConfig::lr_at(int64_t epoch) const {
  int64_t passed = 0;
  for (int64_t m : milestones) passed += epoch >= m ? 1 : 0;
  return lr * std::pow(gamma, double(passed));
}

namespace {

std::regex path_pattern(const std::string& pattern, const char* key, const std::string& where) {
  try {
    return std::regex(pattern, std::regex::ECMAScript | std::regex::icase);
  } catch (const std::regex_error& e) {
    fail(where, std::string("train.augment.") + key + ": not a regular expression (\"" + pattern +
                    "\": " + e.what() + ")");
  }
}

}  // namespace

std::regex AugmentConfig::locomotion_regex(const std::string& where) const {
  return path_pattern(reverse_pattern, "reverse_pattern", where);
}

std::regex AugmentConfig::speed_regex(const std::string& where) const {
  return path_pattern(speed_pattern, "speed_pattern", where);
}

namespace {

// One list of fields per struct, walked by both the JSON writer and the reader.
template <class V>
void visit_fields(OptimizerConfig& c, V& v) {
  v("lr", c.lr);
  v("betas", c.betas);
  v("weight_decay", c.weight_decay);
  v("milestones", c.milestones);
  v("gamma", c.gamma);
}

template <class V>
void visit_fields(VqvaeTrainConfig& c, V& v) {
  v("epochs", c.epochs);
  v("batch_size", c.batch_size);
  v("windows_per_sequence", c.windows_per_sequence);
  visit_fields(c.optimizer, v);
  v("mask_probability", c.mask_probability);
  v("mask_value", c.mask_value);
  v("root_weight", c.root_weight);
  v("vq_weight", c.vq_weight);
  v("fk_weight", c.fk_weight);
  v("hand_weight", c.hand_weight);
}

template <class V>
void visit_fields(DiffusionTrainConfig& c, V& v) {
  v("epochs", c.epochs);
  v("batch_size", c.batch_size);
  v("windows_per_sequence", c.windows_per_sequence);
  visit_fields(c.optimizer, v);
}

template <class V>
void visit_fields(DecoderTrainConfig& c, V& v) {
  v("epochs", c.epochs);
  v("decoder_only_epochs", c.decoder_only_epochs);
  v("encoded_latent_epochs", c.encoded_latent_epochs);
  v("batch_size", c.batch_size);
  v("windows_per_sequence", c.windows_per_sequence);
  visit_fields(c.optimizer, v);
  v("finetune_lr", c.finetune_lr);
  v("root_weight", c.root_weight);
  v("joint_weight", c.joint_weight);
  v("position_weight", c.position_weight);
  v("hand_weight", c.hand_weight);
}

template <class V>
void visit_fields(RefinerTrainConfig& c, V& v) {
  v("epochs", c.epochs);
  v("crop_frames", c.crop_frames);
  v("crops_per_sequence", c.crops_per_sequence);
  v("batch_size", c.batch_size);
  v("sequences", c.sequences);
  visit_fields(c.optimizer, v);
  v("recon_weight", c.recon_weight);
  v("velocity_weight", c.velocity_weight);
  v("stride_velocity_weight", c.stride_velocity_weight);
  v("velocity_stride", c.velocity_stride);
  v("fk_weight", c.fk_weight);
  v("hand_weight", c.hand_weight);
  v("jitter_weight", c.jitter_weight);
  v("input_noise", c.input_noise);
  v("input_dropout", c.input_dropout);
}

template <class V>
void visit_fields(ValidationConfig& c, V& v) {
  v("windows", c.windows);
  v("sequences", c.sequences);
  v("batch_size", c.batch_size);
  v("seed", c.seed);
}

template <class V>
void visit_fields(AugmentConfig& c, V& v) {
  v("mirror", c.mirror);
  v("reverse_locomotion", c.reverse_locomotion);
  v("reverse_pattern", c.reverse_pattern);
  v("speed_copies", c.speed_copies);
  v("speed_pattern", c.speed_pattern);
  v("speed_range", c.speed_range);
  v("bent_copies", c.bent_copies);
  v("spine_degrees", c.spine_degrees);
  v("neck_degrees", c.neck_degrees);
  v("head_share", c.head_share);
  v("crouch_metres", c.crouch_metres);
}

template <class V>
void visit_sections(TrainConfig& c, V& v) {
  v.section("vqvae", c.vqvae);
  v.section("diffusion_upper", c.diffusion_upper);
  v.section("diffusion_lower", c.diffusion_lower);
  v.section("decoder", c.decoder);
  v.section("refiner", c.refiner);
  v.section("validation", c.validation);
  v.section("augment", c.augment);
}

struct Writer {
  json out = json::object();
  template <class T>
  void operator()(const char* key, const T& value) {
    out[key] = value;
  }
  template <class S>
  void section(const char* key, S& s) {
    Writer w;
    visit_fields(s, w);
    out[key] = w.out;
  }
};

struct Reader {
  Reader(const json& in, std::string where, std::string prefix)
      : in(in), where(std::move(where)), prefix(std::move(prefix)) {}
  const json& in;
  std::string where, prefix;
  std::set<std::string> known;

  template <class T>
  void operator()(const char* key, T& value) {
    known.insert(key);
    if (in.contains(key)) json_fields::read(in.at(key), where, "train." + prefix + key, value);
  }
  template <class S>
  void section(const char* key, S& s) {
    known.insert(key);
    if (!in.contains(key)) return;
    const json& sub = in.at(key);
    json_fields::require_object(sub, where, "train." + prefix + key);
    Reader r{sub, where, prefix + key + "."};
    visit_fields(s, r);
    r.reject_unknown();
  }
  void reject_unknown() const { json_fields::reject_unknown(in, known, where, "train." + prefix); }
};

void require(bool ok, const std::string& where, const std::string& what) {
  if (!ok) fail(where, what);
}

void check_optimizer(const OptimizerConfig& o, const std::string& where, const std::string& stage) {
  require(o.lr > 0, where, "train." + stage + ".lr: expected > 0");
  require(o.betas.size() == 2 && o.betas[0] >= 0 && o.betas[0] < 1 && o.betas[1] >= 0 && o.betas[1] < 1,
          where, "train." + stage + ".betas: expected two numbers in [0, 1)");
  require(o.weight_decay >= 0, where, "train." + stage + ".weight_decay: expected >= 0");
  require(o.gamma > 0, where, "train." + stage + ".gamma: expected > 0");
  for (int64_t m : o.milestones)
    require(m >= 0, where, "train." + stage + ".milestones: expected epochs >= 0");
}

void check_common(int64_t epochs, int64_t batch, int64_t per_sequence, const std::string& where,
                  const std::string& stage, const char* per_sequence_key) {
  require(epochs >= 0, where, "train." + stage + ".epochs: expected >= 0");
  require(batch >= 1, where, "train." + stage + ".batch_size: expected >= 1");
  require(per_sequence >= 1, where, "train." + stage + "." + per_sequence_key + ": expected >= 1");
}

}  // namespace

void TrainConfig::validate(const std::string& where) const {
  check_common(vqvae.epochs, vqvae.batch_size, vqvae.windows_per_sequence, where, "vqvae",
               "windows_per_sequence");
  check_optimizer(vqvae.optimizer, where, "vqvae");
  require(vqvae.mask_probability >= 0 && vqvae.mask_probability <= 1, where,
          "train.vqvae.mask_probability: expected a probability in [0, 1]");
  for (const auto* d : {&diffusion_upper, &diffusion_lower}) {
    std::string stage = d == &diffusion_upper ? "diffusion_upper" : "diffusion_lower";
    check_common(d->epochs, d->batch_size, d->windows_per_sequence, where, stage, "windows_per_sequence");
    check_optimizer(d->optimizer, where, stage);
  }
  check_common(decoder.epochs, decoder.batch_size, decoder.windows_per_sequence, where, "decoder",
               "windows_per_sequence");
  check_optimizer(decoder.optimizer, where, "decoder");
  require(decoder.decoder_only_epochs >= 0, where, "train.decoder.decoder_only_epochs: expected >= 0");
  require(decoder.encoded_latent_epochs >= 0 && decoder.encoded_latent_epochs <= decoder.decoder_only_epochs,
          where,
          "train.decoder.encoded_latent_epochs: expected 0 to decoder_only_epochs (" +
              std::to_string(decoder.decoder_only_epochs) + ")");
  require(decoder.finetune_lr > 0, where, "train.decoder.finetune_lr: expected > 0");
  check_common(refiner.epochs, refiner.batch_size, refiner.crops_per_sequence, where, "refiner",
               "crops_per_sequence");
  check_optimizer(refiner.optimizer, where, "refiner");
  require(refiner.crop_frames >= 4, where,
          "train.refiner.crop_frames: expected >= 4 (jitter needs a third difference)");
  require(refiner.sequences >= 0, where, "train.refiner.sequences: expected >= 0 (0: all)");
  require(refiner.velocity_stride >= 1, where, "train.refiner.velocity_stride: expected >= 1");
  require(refiner.input_noise >= 0, where, "train.refiner.input_noise: expected >= 0");
  require(decoder.hand_weight >= 0, where, "train.decoder.hand_weight: expected >= 0");
  require(precision == "bf16" || precision == "fp32", where,
          "train.precision: expected \"bf16\" or \"fp32\", got \"" + precision + "\"");
  require(validation.windows >= 1, where, "train.validation.windows: expected >= 1");
  require(validation.sequences >= 0, where, "train.validation.sequences: expected >= 0 (0: all)");
  require(validation.batch_size >= 1, where, "train.validation.batch_size: expected >= 1");
  augment.locomotion_regex(where);
  augment.speed_regex(where);
  require(augment.speed_copies >= 0, where, "train.augment.speed_copies: expected >= 0");
  require(augment.bent_copies >= 0, where, "train.augment.bent_copies: expected >= 0");
  auto range = [](const std::vector<double>& r, double lo, double hi) {
    return r.size() == 2 && r[0] >= lo && r[0] <= r[1] && r[1] <= hi;
  };
  require(range(augment.speed_range, 0.5, 2), where,
          "train.augment.speed_range: expected [min, max] factors within [0.5, 2]");
  require(range(augment.spine_degrees, -90, 90), where,
          "train.augment.spine_degrees: expected [min, max] within [-90, 90] degrees");
  require(range(augment.neck_degrees, -90, 90), where,
          "train.augment.neck_degrees: expected [min, max] within [-90, 90] degrees");
  require(range(augment.head_share, 0, 1), where,
          "train.augment.head_share: expected [min, max] within [0, 1]");
  require(range(augment.crouch_metres, 0, 0.5), where,
          "train.augment.crouch_metres: expected [min, max] within [0, 0.5] metres");
}

json train_config_to_json(const TrainConfig& config) {
  TrainConfig copy = config;
  Writer w;
  w("seed", copy.seed);
  w("precision", copy.precision);
  visit_sections(copy, w);
  return w.out;
}

TrainConfig train_config_from_json(const json& train, const std::string& where) {
  TrainConfig config;
  if (train.is_null()) return config;
  json_fields::require_object(train, where, "train");
  Reader r{train, where, ""};
  r("seed", config.seed);
  r("precision", config.precision);
  visit_sections(config, r);
  r.reject_unknown();
  config.validate(where);
  return config;
}

json apply_overrides(const json& train, const std::vector<std::string>& sets) {
  json out = train;
  for (const auto& assignment : sets) {
    const std::string where = "--set " + assignment;
    const auto eq = assignment.find('=');
    if (eq == std::string::npos || eq == 0) fail(where, "expected KEY=VALUE, e.g. vqvae.lr=2e-4");
    const std::string path = assignment.substr(0, eq), text = assignment.substr(eq + 1);
    json* node = &out;
    size_t start = 0;
    while (true) {
      const size_t dot = path.find('.', start);
      const std::string key = path.substr(start, dot == std::string::npos ? dot : dot - start);
      if (!node->is_object() || !node->contains(key))
        fail(where, "no training setting '" + path + "' (see the preset's \"train\" object)");
      node = &(*node)[key];
      if (dot == std::string::npos) break;
      start = dot + 1;
    }
    json value;
    try {
      value = json::parse(text);
    } catch (const json::exception&) {
      value = text;
    }
    const bool same_kind =
        (node->is_number() && value.is_number()) || (node->is_array() && value.is_array()) ||
        (node->is_string() && value.is_string()) || (node->is_boolean() && value.is_boolean());
    if (!same_kind || (node->is_number_integer() && !value.is_number_integer()))
      fail(where, "expected " + json_fields::type_word(*node) + ", got " + json_fields::type_word(value));
    *node = value;
  }
  return out;
}

}  // namespace sage::train
