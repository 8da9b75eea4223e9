// The six SAGE training stages (SAGE.md sections 3-6) as StageSpecs for the generic loop.
#include <ATen/autocast_mode.h>

#include <cstdio>
#include <filesystem>
#include <limits>
#include <optional>
#include <sstream>

#include "core/files.h"
#include "core/progress.h"
#include "data/sequence.h"
#include "dist/group.h"
#include "eval/evaluate.h"
#include "model/batch_shard.h"
#include "model/engine_bridge.h"
#include "model/sage_model.h"
#include "sage/error.h"
#include "train/stage_loop.h"

namespace sage::train::detail {

namespace fs = std::filesystem;

namespace {

std::vector<torch::Tensor> parameters_of(const std::vector<torch::nn::Module*>& modules) {
  std::vector<torch::Tensor> params;
  for (auto* m : modules)
    for (const auto& p : m->parameters()) params.push_back(p);
  return params;
}

torch::Tensor long_tensor(const std::vector<int64_t>& values, const torch::Device& device) {
  return torch::tensor(values, torch::TensorOptions().dtype(torch::kLong)).to(device);
}

// CPU autocast to bf16 for the scope (restored after): matrix products and convolutions in
// bf16 on float32 weights, cast once per scope.
class Bf16Autocast {
 public:
  Bf16Autocast()
      : was_enabled_(at::autocast::is_cpu_enabled()), was_dtype_(at::autocast::get_autocast_cpu_dtype()) {
    at::autocast::set_cpu_enabled(true);
    at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
    at::autocast::increment_nesting();
  }
  ~Bf16Autocast() {
    if (at::autocast::decrement_nesting() == 0) at::autocast::clear_cache();
    at::autocast::set_cpu_enabled(was_enabled_);
    at::autocast::set_autocast_cpu_dtype(was_dtype_);
  }
  Bf16Autocast(const Bf16Autocast&) = delete;
  Bf16Autocast& operator=(const Bf16Autocast&) = delete;

 private:
  bool was_enabled_;
  at::ScalarType was_dtype_;
};

// `forward()`, the forward pass of the networks being trained, in the run's precision; its
// output in float32 for the losses.
template <class Fn>
torch::Tensor trained_forward(const RunContext& run, Fn&& forward) {
  if (!run.bf16()) return forward();
  torch::Tensor out;
  {
    Bf16Autocast autocast;
    out = forward();
  }
  return out.to(torch::kFloat);
}

// The engine's copy of the networks a stage keeps frozen, for sampling their latents in a bf16
// run on the CPU (null otherwise: the modules' own forward then). Built after the stage has
// loaded them; the networks it trains are in the copy too, never used from it.
std::shared_ptr<const engine::Model> frozen_engine(RunContext& run) {
  if (!run.bf16() || !run.model()->device().is_cpu()) return nullptr;
  return model::engine_model(*run.model(), engine::best_backend());
}

torch::Tensor sample_frozen(const engine::Diffusion& diffusion, const torch::Tensor& sparse,
                            const torch::Tensor& start, const torch::Tensor& upper = {}) {
  return model::engine_sample(diffusion, sparse, start, upper, nullptr, at::get_num_threads());
}

// A training batch of windows (or crops).
struct Batch {
  torch::Tensor rotations;  // (B, N, J*6)
  torch::Tensor sparse;     // (B, N, S, 18)
  torch::Tensor offsets;    // (B, J, 3)
};

Batch gather_batch(const MotionSet& set, const std::vector<Crop>& crops, int64_t begin, int64_t count) {
  return {gather(set, set.rotations, crops, begin, count), gather(set, set.sparse, crops, begin, count),
          gather_offsets(set, crops, begin, count)};
}

// World positions (B, S, 3) of the observed joints on the last frame of sparse windows.
torch::Tensor observed_positions(const torch::Tensor& sparse) {
  return sparse.select(1, -1).narrow(-1, 12, 3);
}

// Running means of loss terms over validation batches, weighted by batch size; in a
// data-parallel run over every rank's batches.
class TermMeans {
 public:
  void add(const LossTerms& terms, int64_t weight) {
    if (sums_.empty())
      for (const auto& [key, value] : terms) sums_.emplace_back(key, 0.0);
    for (size_t i = 0; i < terms.size(); ++i)
      sums_[i].second += terms[i].second.item<double>() * double(weight);
    count_ += weight;
  }
  // Every rank calls it at the same point.
  void add_to(RunContext& run, Values& out, const std::string& prefix) const {
    Values mine = sums_;
    if (!mine.empty()) mine.emplace_back("", double(count_));
    const Values all = sum_over_ranks(run, mine, "validation");
    if (all.empty()) return;
    const double count = std::max(1.0, all.back().second);
    for (size_t i = 0; i + 1 < all.size(); ++i)
      out.emplace_back(prefix + all[i].first, all[i].second / count);
  }

 private:
  Values sums_;
  int64_t count_ = 0;
};

// Calls `fn(begin, count, counted)` over the validation windows in batches: in a data-parallel
// run over this rank's part of each batch, its random draws those of the whole batch as one
// process draws them (model/batch_shard.h), so that the ranks' figures together are one
// process's. A batch of fewer windows than ranks runs whole on every rank (the same draws) and
// counts on rank 0 (`counted`).
template <class Fn>
void over_validation_windows(RunContext& run, Fn fn) {
  const auto& windows = run.validation_windows();
  const int64_t n = int64_t(windows.size()), step = run.config().validation.batch_size;
  const auto [rank, ranks] = rank_of(run);
  for (int64_t begin = 0; begin < n; begin += step) {
    const int64_t count = std::min(step, n - begin);
    if (ranks == 1 || count < ranks) {
      fn(begin, count, rank == 0);
      continue;
    }
    const auto [offset, local] = shard_of(count, rank, ranks);
    model::BatchShardScope shard({offset, local, count, nullptr});
    fn(begin + offset, local, true);
  }
}

// A fingerprint of the frozen networks before the refiner (every tensor but the refiner's):
// cached refiner inputs are reused only when the same weights made them.
std::string pipeline_fingerprint(model::SageModelImpl& model) {
  torch::NoGradGuard no_grad;
  double sum = 0, abs_sum = 0;
  int64_t count = 0;
  auto add = [&](const std::string& name, const torch::Tensor& t) {
    if (name.rfind("refiner.", 0) == 0) return;
    auto d = t.detach().to(torch::kCPU, torch::kDouble);
    sum += d.sum().item<double>();
    abs_sum += d.abs().sum().item<double>();
    count += d.numel();
  };
  for (const auto& p : model.named_parameters()) add(p.key(), p.value());
  for (const auto& b : model.named_buffers()) add(b.key(), b.value());
  char text[96];
  std::snprintf(text, sizeof text, "%lld %.17g %.17g", static_cast<long long>(count), sum, abs_sum);
  return text;
}

// The pipeline's per-frame outputs before the refiner (infer_unrefined) for every sequence of
// `set`, aligned with its rows. Written to `cache` (with the pipeline's fingerprint beside it),
// and read back from there when `reuse` and the fingerprint matches (a resumed stage trains on
// the very same inputs; retrained networks make new ones). With `decoder_dropout` the decoder
// runs with its dropout on (train.refiner.input_dropout). With `over_ranks` (every rank calls it
// at the same point) the ranks share the sequences (sequence i: rank i % ranks), and every rank
// gets all outputs; not with the decoder's dropout, which draws from the shared generator in
// sequence order: then every rank runs every sequence.
torch::Tensor pipeline_outputs(RunContext& run, const MotionSet& set, const std::string& cache, bool reuse,
                               const std::string& label, bool over_ranks, bool decoder_dropout = false) {
  std::error_code ec;
  const std::string key_path = cache + ".key";
  const std::string key = pipeline_fingerprint(*run.model()) + (decoder_dropout ? " decoder dropout" : "");
  if (reuse && fs::is_regular_file(cache, ec) && fs::is_regular_file(key_path, ec) &&
      read_file(key_path) == key) {
    torch::Tensor cached;
    std::istringstream in(read_file(cache));
    torch::load(cached, in);
    if (cached.dim() == 2 && cached.size(0) == set.rows()) return cached.to(run.device());
  }
  auto& model = run.model();
  model->eval();
  model::InferenceOptions options;
  options.batch_size = run.config().validation.batch_size;
  if (decoder_dropout) {
    model->decoder->train();
    options.backend = "libtorch";  // the engine has no dropout
  }
  const auto [rank, ranks] = rank_of(run);
  const bool shared = over_ranks && ranks > 1 && !decoder_dropout;
  torch::Tensor all = torch::zeros({set.rows(), run.model_config().motion_dim()},
                                   torch::TensorOptions().device(run.device()));
  std::optional<Progress> progress;
  if (!run.options().quiet) progress.emplace(label, set.size(), "seq");
  for (int64_t i = 0; i < set.size(); ++i) {
    if (shared && i % ranks != rank) continue;
    options.generator = model::make_generator(run.config().validation.seed + uint64_t(i));
    set.rows_of(all, i).copy_(model->infer_unrefined(set.rows_of(set.sparse, i), options).detach());
    if (progress) progress->update(i + 1);
  }
  if (progress) progress->finish();
  model->eval();
  // Each rank's sequences in zeros elsewhere: the sum is every output, exactly.
  if (shared) run.options().group->all_reduce_sum({all}, label);
  if (!run.writes_files()) return all;
  std::ostringstream out;
  torch::save(all.cpu(), out);
  write_file_atomic(cache, out.str());
  write_file_atomic(key_path, key);
  return all;
}

LossTerms vqvae_batch_loss(RunContext& run, model::VqvaeImpl& vqvae, const std::vector<int64_t>& part,
                           bool upper, const Batch& b, c10::optional<at::Generator> mask_generator) {
  const auto& cfg = run.config().vqvae;
  const int64_t B = b.rotations.size(0), N = b.rotations.size(1);
  const int64_t J = run.model_config().joints;
  torch::Tensor part_rot =
      b.rotations.view({B, N, J, 6}).index_select(2, long_tensor(part, b.rotations.device()));
  int64_t root_slot = -1;
  for (size_t i = 0; i < part.size(); ++i)
    if (part[i] == 0) root_slot = int64_t(i);
  torch::Tensor input =
      mask_part_joints(part_rot, root_slot, cfg.mask_probability, cfg.mask_value, mask_generator);
  model::VqvaeOutput out;
  torch::Tensor reconstruction = trained_forward(run, [&] {
    out = vqvae.forward(input, b.sparse);
    return out.reconstruction;
  });
  const int64_t P = int64_t(part.size());
  VqvaeLossWeights w{cfg.root_weight, cfg.vq_weight, cfg.fk_weight, cfg.hand_weight};
  return vqvae_loss(reconstruction.select(1, -1), part_rot.select(1, -1).reshape({B, P * 6}),
                    out.vq_loss + out.contrastive_loss, part, b.offsets, run.train_set().parents,
                    observed_positions(b.sparse), run.observed(), w, upper);
}

StageSpec vqvae_stage(RunContext& run, bool upper) {
  StageSpec spec;
  spec.stage = upper ? Stage::VqvaeUpper : Stage::VqvaeLower;
  const auto& cfg = run.config().vqvae;
  auto& model = run.model();
  model::VqvaeImpl* vqvae = (upper ? model->vqvae_upper : model->vqvae_lower).get();
  const std::vector<int64_t> part = upper ? run.model_config().upper_joints : run.model_config().lower_joints;
  spec.epochs = cfg.epochs;
  spec.batch_size = cfg.batch_size;
  spec.saved = {{upper ? "vqvae_upper" : "vqvae_lower", vqvae}};
  spec.make_optimizer = [&run, vqvae](int) {
    const auto& o = run.config().vqvae.optimizer;
    return make_adamw(vqvae->parameters(), o, o.lr);
  };
  spec.learning_rate = [&run](int64_t epoch) { return run.config().vqvae.optimizer.lr_at(epoch); };
  spec.set_modes = [&run, vqvae](int64_t) {
    run.model()->eval();
    vqvae->train();
  };
  spec.plan = [&run](std::mt19937_64& rng) {
    return draw_crops(run.train_set(), run.model_config().window, run.config().vqvae.windows_per_sequence,
                      rng);
  };
  spec.step = [&run, vqvae, part, upper](const std::vector<Crop>& plan, const StepBatch& batch, int64_t) {
    return vqvae_batch_loss(run, *vqvae, part, upper,
                            gather_batch(run.train_set(), plan, batch.first(), batch.local), c10::nullopt);
  };
  spec.validate = [&run, vqvae, part, upper](int64_t) {
    Values out;
    if (run.validation_windows().empty()) return out;
    vqvae->eval();
    at::Generator masks = model::make_generator(run.config().validation.seed);
    TermMeans means;
    over_validation_windows(run, [&](int64_t begin, int64_t count, bool counted) {
      Batch b = gather_batch(run.validation_set(), run.validation_windows(), begin, count);
      LossTerms terms = vqvae_batch_loss(run, *vqvae, part, upper, b, masks);
      if (counted) means.add(terms, count);
    });
    means.add_to(run, out, "val_");
    return out;
  };
  return spec;
}

// zq of the frozen VQ-VAE of a part for ground-truth windows.
torch::Tensor target_latent(RunContext& run, model::VqvaeImpl& vqvae, const std::vector<int64_t>& part,
                            const Batch& b) {
  torch::NoGradGuard no_grad;
  const int64_t B = b.rotations.size(0), N = b.rotations.size(1);
  torch::Tensor part_rot = b.rotations.view({B, N, run.model_config().joints, 6})
                               .index_select(2, long_tensor(part, b.rotations.device()));
  return vqvae.quantize(vqvae.encode(part_rot, b.sparse)).zq;
}

StageSpec diffusion_stage(RunContext& run, bool upper) {
  StageSpec spec;
  spec.stage = upper ? Stage::DiffusionUpper : Stage::DiffusionLower;
  auto& model = run.model();
  if (upper) {
    run.load_stage_weights(Stage::VqvaeUpper);
  } else {
    run.load_stage_weights(Stage::VqvaeLower);
    run.load_stage_weights(Stage::DiffusionUpper);
  }
  const DiffusionTrainConfig cfg = upper ? run.config().diffusion_upper : run.config().diffusion_lower;
  model::LatentDiffusionImpl* diffusion = (upper ? model->diffusion_upper : model->diffusion_lower).get();
  model::VqvaeImpl* vqvae = (upper ? model->vqvae_upper : model->vqvae_lower).get();
  const std::vector<int64_t> part = upper ? run.model_config().upper_joints : run.model_config().lower_joints;
  const double sigma = run.model_config().diffusion.init_noise_sigma;
  spec.epochs = cfg.epochs;
  spec.batch_size = cfg.batch_size;
  spec.saved = {{upper ? "diffusion_upper" : "diffusion_lower", diffusion}};
  spec.make_optimizer = [cfg, diffusion](int) {
    return make_adamw(diffusion->parameters(), cfg.optimizer, cfg.optimizer.lr);
  };
  spec.learning_rate = [cfg](int64_t epoch) { return cfg.optimizer.lr_at(epoch); };
  spec.set_modes = [&run, diffusion](int64_t) {
    run.model()->eval();
    diffusion->train();
  };
  spec.plan = [&run, cfg](std::mt19937_64& rng) {
    return draw_crops(run.train_set(), run.model_config().window, cfg.windows_per_sequence, rng);
  };
  // The lower model is conditioned on the upper latents the trained upper model predicts
  // (in training on the engine in a bf16 run, as inference samples them; validation always
  // on the module).
  std::shared_ptr<const engine::Model> frozen = upper ? nullptr : frozen_engine(run);
  auto upper_condition = [&run, upper, sigma](const Batch& b, c10::optional<at::Generator> generator,
                                              const engine::Model* fast) {
    if (upper) return torch::Tensor();
    torch::NoGradGuard no_grad;
    auto& m = run.model();
    torch::Tensor start = m->initial_latent(b.sparse.size(0), sigma, generator);
    return fast ? sample_frozen(fast->diffusion_upper(), b.sparse, start)
                : m->diffusion_upper->sample(b.sparse, start);
  };
  spec.step = [&run, vqvae, diffusion, part, upper_condition, frozen](const std::vector<Crop>& plan,
                                                                      const StepBatch& batch, int64_t) {
    Batch b = gather_batch(run.train_set(), plan, batch.first(), batch.local);
    torch::Tensor target = target_latent(run, *vqvae, part, b);
    torch::Tensor upper = upper_condition(b, c10::nullopt, frozen.get());
    torch::Tensor predicted =
        trained_forward(run, [&] { return diffusion->forward(target, b.sparse, upper); });
    return diffusion_loss(predicted, target);
  };
  spec.validate = [&run, vqvae, diffusion, part, upper_condition, sigma](int64_t) {
    Values out;
    if (run.validation_windows().empty()) return out;
    run.model()->eval();
    at::Generator generator = model::make_generator(run.config().validation.seed);
    TermMeans objective, sampled;
    over_validation_windows(run, [&](int64_t begin, int64_t count, bool counted) {
      Batch b = gather_batch(run.validation_set(), run.validation_windows(), begin, count);
      torch::Tensor target = target_latent(run, *vqvae, part, b);
      torch::Tensor upper = upper_condition(b, generator, nullptr);
      LossTerms objective_terms =
          diffusion_loss(diffusion->forward(target, b.sparse, upper, generator), target);
      torch::Tensor start = run.model()->initial_latent(count, sigma, generator);
      LossTerms sampled_terms = diffusion_loss(diffusion->sample(b.sparse, start, upper), target);
      if (!counted) return;
      objective.add(objective_terms, count);
      sampled.add(sampled_terms, count);
    });
    objective.add_to(run, out, "val_");
    // The reverse process as inference runs it, against the same target.
    Values s;
    sampled.add_to(run, s, "");
    if (!s.empty()) out.emplace_back("val_sample", s.front().second);
    return out;
  };
  return spec;
}

// Whether metric sequence `i` is this rank's to evaluate (every rank calls it at the same
// point): in a data-parallel run sequence i is rank i % ranks's; alone, every one.
bool rank_takes_sequence(RunContext& run, int64_t i, bool over_ranks) {
  const auto [rank, ranks] = rank_of(run);
  return !over_ranks || i % ranks == rank;
}

// Evaluation metrics (SAGE.md section 7, the per-sequence evaluation of `sage eval`) of
// per-frame 6D predictions (T, J*6) of the metric sequences, averaged over sequences. With
// `over_ranks` (every rank calls it at the same point), each rank evaluates its sequences and
// every rank returns the mean over all of them.
Values metrics_of(RunContext& run, const std::function<torch::Tensor(int64_t)>& predict,
                  bool over_ranks = true) {
  const auto& sequences = run.metric_sequences();
  Values sums;  // every field on every rank, so that rank 0 names them all
  for (const auto& field : eval::metric_fields()) sums.emplace_back(field.key, 0.0);
  int64_t count = 0;
  for (size_t i = 0; i < sequences.size(); ++i) {
    const data::PreparedSequence& seq = sequences[i];
    if (seq.num_frames() < eval::kMinMetricFrames || !rank_takes_sequence(run, int64_t(i), over_ranks))
      continue;
    const std::string& where = run.metric_set().paths[i];
    torch::Tensor rotations =
        eval::prediction_to_rotations(predict(int64_t(i)).cpu(), seq.num_frames(), where);
    const eval::Metrics metrics = eval::evaluate_sequence(seq, rotations, where);
    size_t f = 0;
    for (const auto& field : eval::metric_fields()) sums[f++].second += metrics.*field.value;
    ++count;
  }
  sums.emplace_back("", double(count));
  if (over_ranks) sums = sum_over_ranks(run, sums, "validation metrics");
  Values out;
  if (sums.empty() || sums.back().second == 0) return out;
  for (size_t f = 0; f + 1 < sums.size(); ++f)
    out.emplace_back(sums[f].first, sums[f].second / sums.back().second);
  return out;
}

// Where the decoder's latents come from: the diffusion models' reverse processes (trained
// with the decoder in `Joint` steps, frozen otherwise) or the VQ-VAEs' encodings of the truth.
enum class DecoderLatents { Sampled, Joint, Encoded };

// `frozen`: in Sampled steps of a bf16 run, the engine that samples the latents (null: the
// modules sample them; validation).
LossTerms decoder_batch_loss(RunContext& run, const Batch& b, DecoderLatents latents,
                             c10::optional<at::Generator> generator, const engine::Model* frozen) {
  auto& m = run.model();
  const auto& cfg = run.config().decoder;
  const auto& mc = run.model_config();
  const double sigma = mc.diffusion.init_noise_sigma;
  const int64_t B = b.sparse.size(0);
  torch::Tensor motion;
  if (latents == DecoderLatents::Joint) {
    torch::Tensor upper_start = m->initial_latent(B, sigma, generator);
    torch::Tensor lower_start = m->initial_latent(B, sigma, generator);
    motion =
        trained_forward(run, [&] { return m->predict_windows(b.sparse, upper_start, lower_start).motion; });
  } else {
    torch::Tensor upper, lower;
    if (latents == DecoderLatents::Encoded) {
      upper = target_latent(run, *m->vqvae_upper, mc.upper_joints, b);
      lower = target_latent(run, *m->vqvae_lower, mc.lower_joints, b);
    } else {
      torch::NoGradGuard no_grad;
      torch::Tensor upper_start = m->initial_latent(B, sigma, generator);
      torch::Tensor lower_start = m->initial_latent(B, sigma, generator);
      upper = frozen ? sample_frozen(frozen->diffusion_upper(), b.sparse, upper_start)
                     : m->diffusion_upper->sample(b.sparse, upper_start);
      lower = frozen ? sample_frozen(frozen->diffusion_lower(), b.sparse, lower_start, upper)
                     : m->diffusion_lower->sample(b.sparse, lower_start, upper);
    }
    motion = trained_forward(run, [&] { return m->decoder(upper, lower, b.sparse); });
  }
  DecoderLossWeights w{cfg.root_weight, cfg.joint_weight, cfg.position_weight, cfg.hand_weight};
  return decoder_loss(motion.select(1, -1), b.rotations.select(1, -1), b.offsets, run.train_set().parents,
                      run.observed().head, run.observed().hands, w);
}

StageSpec decoder_stage(RunContext& run) {
  StageSpec spec;
  spec.stage = Stage::Decoder;
  run.load_stage_weights(Stage::DiffusionUpper);
  run.load_stage_weights(Stage::DiffusionLower);
  auto& model = run.model();
  const auto cfg = run.config().decoder;
  // The encoded-latent epochs decode the trained VQ-VAEs' latents of the true motion.
  if (cfg.encoded_latent_epochs > 0)
    for (Stage s : {Stage::VqvaeUpper, Stage::VqvaeLower}) run.load_stage_weights(s);
  spec.epochs = cfg.epochs;
  spec.batch_size = cfg.batch_size;
  spec.saved = {{"diffusion_upper", model->diffusion_upper.get()},
                {"diffusion_lower", model->diffusion_lower.get()},
                {"decoder", model->decoder.get()}};
  spec.phase = [cfg](int64_t epoch) { return epoch < cfg.decoder_only_epochs ? 0 : 1; };
  spec.make_optimizer = [&run, cfg](int phase) {
    auto& m = run.model();
    if (phase == 0) return make_adamw(m->decoder->parameters(), cfg.optimizer, cfg.optimizer.lr);
    return make_adamw(parameters_of({m->diffusion_upper.get(), m->diffusion_lower.get(), m->decoder.get()}),
                      cfg.optimizer, cfg.finetune_lr);
  };
  spec.learning_rate = [cfg](int64_t epoch) {
    const double base = epoch < cfg.decoder_only_epochs ? cfg.optimizer.lr : cfg.finetune_lr;
    return base * cfg.optimizer.lr_at(epoch) / cfg.optimizer.lr;
  };
  spec.set_modes = [&run, cfg](int64_t epoch) {
    auto& m = run.model();
    m->eval();
    m->decoder->train();
    if (epoch >= cfg.decoder_only_epochs) {
      m->diffusion_upper->train();
      m->diffusion_lower->train();
    }
  };
  spec.plan = [&run, cfg](std::mt19937_64& rng) {
    return draw_crops(run.train_set(), run.model_config().window, cfg.windows_per_sequence, rng);
  };
  std::shared_ptr<const engine::Model> frozen =
      cfg.decoder_only_epochs > cfg.encoded_latent_epochs ? frozen_engine(run) : nullptr;
  spec.step = [&run, cfg, frozen](const std::vector<Crop>& plan, const StepBatch& batch, int64_t epoch) {
    const DecoderLatents latents = epoch < cfg.encoded_latent_epochs ? DecoderLatents::Encoded
                                   : epoch < cfg.decoder_only_epochs ? DecoderLatents::Sampled
                                                                     : DecoderLatents::Joint;
    return decoder_batch_loss(run, gather_batch(run.train_set(), plan, batch.first(), batch.local), latents,
                              c10::nullopt, frozen.get());
  };
  spec.validate = [&run](int64_t) {
    Values out;
    if (run.validation_windows().empty()) return out;
    auto& m = run.model();
    m->eval();
    at::Generator generator = model::make_generator(run.config().validation.seed);
    TermMeans means;
    over_validation_windows(run, [&](int64_t begin, int64_t count, bool counted) {
      Batch b = gather_batch(run.validation_set(), run.validation_windows(), begin, count);
      LossTerms terms = decoder_batch_loss(run, b, DecoderLatents::Sampled, generator, nullptr);
      if (counted) means.add(terms, count);
    });
    means.add_to(run, out, "val_");
    const MotionSet& set = run.metric_set();
    model::InferenceOptions options;
    options.batch_size = run.config().validation.batch_size;
    for (const auto& v : metrics_of(run, [&](int64_t i) {
           options.generator = model::make_generator(run.config().validation.seed + uint64_t(i));
           return m->infer_unrefined(set.rows_of(set.sparse, i), options);
         }))
      out.push_back(v);
    return out;
  };
  return spec;
}

// How much MPJPE (cm) the refiner may add for its smoothing.
constexpr double kRefinerMpjpeBudget = 0.1;

StageSpec refiner_stage(RunContext& run) {
  StageSpec spec;
  spec.stage = Stage::Refiner;
  for (Stage s : {Stage::VqvaeUpper, Stage::VqvaeLower, Stage::Decoder}) run.load_stage_weights(s);
  auto& model = run.model();
  // The refiner starts as the identity (its residual layer at zero): a short schedule then only
  // adds corrections to the pipeline's output instead of first undoing a random residual (with
  // the default initialisation, 3 epochs on the sage-small run left MPJPE 1.5 cm worse than no
  // refiner). A resumed stage loads its checkpoint over this.
  model->refiner->start_as_identity();
  const auto cfg = run.config().refiner;
  const std::string dir = run.stage_dir(Stage::Refiner);
  fs::create_directories(dir);
  // The frozen pipeline runs once per sequence; the refiner trains on crops of its outputs.
  const MotionSet& all = run.train_set();
  std::vector<int64_t> chosen = random_subset(all, cfg.sequences, run.config().seed);
  std::shared_ptr<const MotionSet> train =
      int64_t(chosen.size()) == all.size() ? std::shared_ptr<const MotionSet>(&all, [](const MotionSet*) {})
                                           : std::make_shared<const MotionSet>(select_sequences(all, chosen));
  auto inputs = std::make_shared<torch::Tensor>(
      pipeline_outputs(run, *train, (fs::path(dir) / "train_inputs.pt").string(), run.options().resume,
                       "refiner inputs (train)", /*over_ranks=*/true, cfg.input_dropout));
  auto val_inputs = std::make_shared<torch::Tensor>();
  if (run.metric_set().size() > 0)
    *val_inputs = pipeline_outputs(run, run.metric_set(), (fs::path(dir) / "validation_inputs.pt").string(),
                                   run.options().resume, "refiner inputs (validation)", /*over_ranks=*/true);
  spec.epochs = cfg.epochs;
  spec.batch_size = cfg.batch_size;
  spec.saved = {{"refiner", model->refiner.get()}};
  spec.make_optimizer = [&run, cfg](int) {
    return make_adamw(run.model()->refiner->parameters(), cfg.optimizer, cfg.optimizer.lr);
  };
  spec.learning_rate = [cfg](int64_t epoch) { return cfg.optimizer.lr_at(epoch); };
  spec.set_modes = [&run](int64_t) {
    run.model()->eval();
    run.model()->refiner->train();
  };
  spec.plan = [train, cfg](std::mt19937_64& rng) {
    return draw_crops(*train, cfg.crop_frames, cfg.crops_per_sequence, rng);
  };
  RefinerLossWeights w{cfg.recon_weight, cfg.velocity_weight, cfg.stride_velocity_weight, cfg.fk_weight,
                       cfg.hand_weight,  cfg.jitter_weight,   cfg.velocity_stride};
  spec.step = [&run, train, inputs, w, noise = cfg.input_noise](const std::vector<Crop>& plan,
                                                                const StepBatch& batch, int64_t) {
    // Crops of one step share the shortest one's length (sequences shorter than a crop), over
    // the whole batch.
    int64_t length = plan[size_t(batch.begin)].length;
    for (int64_t i = batch.begin; i < batch.begin + batch.count; ++i)
      length = std::min(length, plan[size_t(i)].length);
    std::vector<Crop> crops(plan.begin() + batch.first(), plan.begin() + batch.first() + batch.local);
    for (auto& c : crops) c.length = length;
    const int64_t count = batch.local;
    torch::Tensor input = gather(*train, *inputs, crops, 0, count);
    if (noise > 0)
      input = input + noise * model::draw_batch_rows(input.sizes(), [&](at::IntArrayRef whole) {
                        return model::current_batch_shard() ? torch::randn(whole, input.options())
                                                            : torch::randn_like(input);
                      });
    torch::Tensor target = gather(*train, train->rotations, crops, 0, count);
    torch::Tensor refined =
        trained_forward(run, [&] { return run.model()->refiner->forward(input).refined; });
    return refiner_loss(refined, target, gather_offsets(*train, crops, 0, count), train->parents,
                        run.observed(), w);
  };
  spec.validate = [&run, val_inputs, w](int64_t) {
    Values out;
    const MotionSet& set = run.metric_set();
    if (set.size() == 0) return out;
    auto& m = run.model();
    m->eval();
    TermMeans means;
    auto refine = [&](int64_t i) {
      return m->refiner->forward(set.rows_of(*val_inputs, i).unsqueeze(0)).refined.squeeze(0);
    };
    for (int64_t i = 0; i < set.size(); ++i) {
      if (set.frames[size_t(i)] < 4 || !rank_takes_sequence(run, i, true)) continue;
      std::vector<Crop> whole{{i, 0, set.frames[size_t(i)]}};
      means.add(refiner_loss(refine(i).unsqueeze(0), gather(set, set.rotations, whole, 0, 1),
                             gather_offsets(set, whole, 0, 1), set.parents, run.observed(), w),
                1);
    }
    means.add_to(run, out, "val_");
    for (const auto& v : metrics_of(run, refine)) out.push_back(v);
    return out;
  };
  // The refiner ships only where it helps: smoother motion (lower MPJVE, jitter no higher) at
  // no more than kRefinerMpjpeBudget cm of MPJPE above the unrefined pipeline (its identity
  // start, epoch 0). When no epoch qualifies the identity ships and `train all` turns the
  // refiner off by default in model.sage.
  spec.score = [](const nlohmann::json& record, const nlohmann::json& start) {
    constexpr double kRejected = std::numeric_limits<double>::max();
    for (const char* key : {"mpjpe", "mpjve", "pred_jitter"})
      if (!record.contains(key) || !start.contains(key)) return kRejected;
    if (record["mpjpe"].get<double>() > start["mpjpe"].get<double>() + kRefinerMpjpeBudget) return kRejected;
    if (record["pred_jitter"].get<double>() > start["pred_jitter"].get<double>()) return kRejected;
    return record["mpjve"].get<double>();
  };
  return spec;
}

nlohmann::json values_json(const Values& values) {
  nlohmann::json out = nlohmann::json::object();
  for (const auto& [key, value] : values) out[key] = value;
  return out;
}

// What the pipeline's stages could give at best, per frame (T, J*6) of metric sequence i by the
// online protocol, from the VQ-VAEs' latents of the true motion (zq) instead of the diffusion
// models': decoded by the full-body decoder, or by the VQ-VAEs' own decoders (the upper part,
// root included, from the upper one; the other joints from the lower one). The first is the
// pipeline with exact diffusion models; the second bounds what the latents carry.
enum class TrueLatentDecoding { FullBodyDecoder, VqvaeDecoders };

torch::Tensor decoded_true_latents(RunContext& run, int64_t i, TrueLatentDecoding decoding) {
  const MotionSet& set = run.metric_set();
  auto& m = run.model();
  const auto& mc = run.model_config();
  torch::Tensor sparse = model::sliding_windows(set.rows_of(set.sparse, i), mc.window);
  torch::Tensor rotations = model::sliding_windows(set.rows_of(set.rotations, i), mc.window);
  const int64_t T = sparse.size(0), step = run.config().validation.batch_size;
  std::vector<torch::Tensor> frames;
  for (int64_t begin = 0; begin < T; begin += step) {
    const int64_t count = std::min(step, T - begin);
    Batch b{rotations.narrow(0, begin, count), sparse.narrow(0, begin, count), {}};
    torch::Tensor upper = target_latent(run, *m->vqvae_upper, mc.upper_joints, b);
    torch::Tensor lower = target_latent(run, *m->vqvae_lower, mc.lower_joints, b);
    if (decoding == TrueLatentDecoding::FullBodyDecoder) {
      frames.push_back(m->decoder(upper, lower, b.sparse).select(1, -1));
      continue;
    }
    torch::Tensor body = torch::empty({count, mc.joints, 6}, rotations.options());
    const torch::Tensor lower_rotations = m->vqvae_lower->decode(lower).select(1, -1).view({count, -1, 6});
    const torch::Tensor upper_rotations = m->vqvae_upper->decode(upper).select(1, -1).view({count, -1, 6});
    body.index_copy_(1, long_tensor(mc.lower_joints, body.device()), lower_rotations);
    body.index_copy_(1, long_tensor(mc.upper_joints, body.device()), upper_rotations);
    frames.push_back(body.view({count, -1}));
  }
  return torch::cat(frames, 0);
}

}  // namespace

nlohmann::json reference_metrics(RunContext& run) {
  const MotionSet& set = run.metric_set();
  if (set.size() == 0) return nlohmann::json();
  torch::Tensor unrefined =
      pipeline_outputs(run, set, (fs::path(run.stage_dir(Stage::Refiner)) / "validation_inputs.pt").string(),
                       /*reuse=*/true, "pipeline (validation)", /*over_ranks=*/false);
  auto& m = run.model();
  m->eval();
  torch::NoGradGuard no_grad;
  torch::Tensor mean_pose = run.train_set().rotations.mean(0);
  nlohmann::json out = {
      {"split", "validation"},
      {"sequences", set.paths},
      {"model", values_json(metrics_of(
                    run,
                    [&](int64_t i) {
                      return m->refiner->forward(set.rows_of(unrefined, i).unsqueeze(0)).refined.squeeze(0);
                    },
                    false))},
      {"without_refiner", values_json(metrics_of(
                              run, [&](int64_t i) { return set.rows_of(unrefined, i); }, false))},
      {"mean_training_pose", values_json(metrics_of(
                                 run,
                                 [&](int64_t i) {
                                   return mean_pose.expand({set.frames[size_t(i)], mean_pose.size(0)});
                                 },
                                 false))},
      {"decoder_on_true_latents",
       values_json(metrics_of(
           run, [&](int64_t i) { return decoded_true_latents(run, i, TrueLatentDecoding::FullBodyDecoder); },
           false))},
      {"vqvae_reconstruction",
       values_json(metrics_of(
           run, [&](int64_t i) { return decoded_true_latents(run, i, TrueLatentDecoding::VqvaeDecoders); },
           false))}};
  return out;
}

StageSpec make_stage(RunContext& run, Stage stage) {
  switch (stage) {
    case Stage::VqvaeUpper: return vqvae_stage(run, true);
    case Stage::VqvaeLower: return vqvae_stage(run, false);
    case Stage::DiffusionUpper: return diffusion_stage(run, true);
    case Stage::DiffusionLower: return diffusion_stage(run, false);
    case Stage::Decoder: return decoder_stage(run);
    case Stage::Refiner: return refiner_stage(run);
  }
  fail("sage train", "unknown stage");
}

}  // namespace sage::train::detail
