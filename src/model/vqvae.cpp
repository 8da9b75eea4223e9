#include "model/vqvae.h"

#include "model/batch_shard.h"

namespace sage::model {

namespace nn = torch::nn;
namespace F = torch::nn::functional;

// Constants of the released entry re-initialisation: d = exp(-(usage * entries * 10) /
// (1 - decay) - 1e-3).
constexpr double kReinitUsageScale = 10.0;
constexpr double kReinitOffset = 1e-3;

VectorQuantizerImpl::VectorQuantizerImpl(const engine::VqvaeConfig& config) : config_(config) {
  const int64_t dim = config.latent_dim / config.codebooks;
  embed_prob = register_buffer("embed_prob", torch::zeros({config.codebook_size, config.codebooks}));
  embeddings = register_module("embeddings", nn::ModuleList());
  torch::NoGradGuard no_grad;
  for (int64_t i = 0; i < config.codebooks; ++i) {
    nn::Embedding e(config.codebook_size, dim);
    e->weight.uniform_(-1.0 / config.codebook_size, 1.0 / config.codebook_size);
    embeddings->push_back(e);
  }
}

torch::Tensor VectorQuantizerImpl::similarity(const torch::Tensor& features, int64_t i) {
  // The released expansion |f|^2 - 2 f.e + |e|^2, so that ties and rounding match.
  torch::Tensor et = codebook(i)->weight.t();
  return -(features.pow(2).sum(1, true) - 2 * features.mm(et) + et.pow(2).sum(0, true));
}

torch::Tensor VectorQuantizerImpl::contrastive_logits(const torch::Tensor& similarities) const {
  const int64_t m = similarities.size(0);
  const int64_t entries = config_.codebooks * config_.codebook_size;
  torch::Tensor sorted = std::get<0>(similarities.sort(0));  // ascending: nearest last
  const int64_t n_pos = std::max<int64_t>(1, m / entries);
  torch::Tensor pos = sorted.narrow(0, m - n_pos, n_pos).mean(0, true);
  torch::Tensor neg = sorted.narrow(0, 0, m / 2);
  return torch::cat({pos, neg}, 0).t() / config_.contrastive_temperature;
}

void VectorQuantizerImpl::update_codebooks(const std::vector<torch::Tensor>& features,
                                           const std::vector<torch::Tensor>& similarities,
                                           const std::vector<torch::Tensor>& assignments) {
  torch::NoGradGuard no_grad;
  const double decay = config_.usage_decay;
  const double entries = double(config_.codebooks * config_.codebook_size);
  for (int64_t i = 0; i < config_.codebooks; ++i) {
    torch::Tensor one_hot = F::one_hot(assignments[i], config_.codebook_size).to(torch::kFloat);
    torch::Tensor usage = embed_prob.select(1, i);
    usage.mul_(decay).add_(one_hot.mean(0), 1 - decay);
  }
  for (int64_t i = 0; i < config_.codebooks; ++i) {
    torch::Tensor closest = similarities[i].detach().argmax(0);  // (entries,)
    torch::Tensor anchor = features[i].detach().index_select(0, closest);
    torch::Tensor d =
        torch::exp(-(embed_prob.select(1, i) * entries * kReinitUsageScale) / (1 - decay) - kReinitOffset)
            .unsqueeze(1);
    torch::Tensor& weight = codebook(i)->weight;
    // set_data: the graph of this step keeps the entries it used (as the released code does).
    weight.set_data(weight.detach() * (1 - d) + anchor * d);
  }
}

QuantizerOutput VectorQuantizerImpl::forward(const torch::Tensor& encoded) {
  TORCH_CHECK(encoded.dim() == 3 && encoded.size(2) == config_.latent_dim, "quantizer: expected (B, T, ",
              config_.latent_dim, "), got ", encoded.sizes());
  // Float32 whatever the caller's autocast: distances in bf16 would change which entry is
  // nearest, and the losses and codebook updates need float32.
  c10::impl::ExcludeDispatchKeyGuard no_autocast(c10::DispatchKey::AutocastCPU);
  const torch::Tensor z = encoded.to(torch::kFloat);
  const int64_t dim = config_.latent_dim / config_.codebooks;
  // In training the batch statistics (usage, restarts, contrastive term) are over the whole
  // batch: in a data-parallel step every rank's features (model/batch_shard.h), so that each
  // rank makes the same codebook updates one process makes.
  const bool statistics = is_training();
  std::vector<torch::Tensor> quantized, indices, features, similarities;
  for (int64_t i = 0; i < config_.codebooks; ++i) {
    torch::Tensor chunk = z.narrow(2, i * dim, dim);
    torch::Tensor flat = chunk.reshape({-1, dim});
    torch::Tensor all = statistics ? gather_batch_rows(flat) : flat;
    torch::Tensor all_sim = similarity(all, i);
    torch::Tensor sim = statistics ? own_batch_rows(all_sim) : all_sim;
    torch::Tensor idx = sim.argmax(1);
    quantized.push_back(codebook(i)->weight.index_select(0, idx).view(chunk.sizes()));
    indices.push_back(idx.view({z.size(0), z.size(1)}));
    features.push_back(all);
    similarities.push_back(all_sim);
  }
  torch::Tensor zq = torch::cat(quantized, 2);
  QuantizerOutput out;
  out.commitment = (zq.detach() - z).pow(2).mean(-1) + config_.beta * (zq - z.detach()).pow(2).mean(-1);
  out.zq = z + (zq - z).detach();
  out.indices = torch::stack(indices, 2);
  out.contrastive = torch::zeros({}, z.options());
  if (is_training()) {
    for (int64_t i = 0; i < config_.contrastive_codebooks; ++i) {
      torch::Tensor logits = contrastive_logits(similarities[i]);
      torch::Tensor target = torch::zeros({logits.size(0)}, z.options().dtype(torch::kLong));
      out.contrastive = out.contrastive + F::cross_entropy(logits, target);
    }
    std::vector<torch::Tensor> assignments;
    for (const auto& sim : similarities) assignments.push_back(sim.argmax(1));
    update_codebooks(features, similarities, assignments);
  }
  return out;
}

torch::Tensor VectorQuantizerImpl::lookup(const torch::Tensor& indices) {
  std::vector<torch::Tensor> parts;
  for (int64_t i = 0; i < config_.codebooks; ++i)
    parts.push_back(codebook(i)->forward(indices.select(-1, i)));
  return torch::cat(parts, -1);
}

VqvaeImpl::VqvaeImpl(const engine::VqvaeConfig& config, int64_t part_joints, int64_t sparse_joints)
    : part_joints_(part_joints), sparse_joints_(sparse_joints) {
  const int64_t w = config.width;
  emb = register_module("emb", nn::Linear(part_joints * 24, w));
  up_sparse = register_module("up_sparse", nn::Conv1d(nn::Conv1dOptions(sparse_joints, part_joints, 1)));
  StackOptions stack;
  stack.width = w;
  stack.heads = config.heads;
  stack.mlp_ratio = config.mlp_ratio;
  stack.block_dropout = config.block_dropout;
  stack.max_length = config.max_length;
  stack.layers = config.encoder_layers;
  stack.input_dropout = config.encoder_dropout;
  stack.down_sample = true;
  encoder_ = TransformerStack(stack);
  encoder_stacks = register_module("encoder_stacks", nn::ModuleList(encoder_));
  quant_emb = register_module("quant_emb", nn::Linear(w, config.latent_dim));
  post_quant_emb = register_module("post_quant_emb", nn::Linear(config.latent_dim, w));
  stack.layers = config.decoder_layers;
  stack.input_dropout = config.decoder_dropout;
  stack.down_sample = false;
  decoder_ = TransformerStack(stack);
  decoder_stacks = register_module("decoder_stacks", nn::ModuleList(decoder_));
  reg_body = register_module("reg_body",
                             nn::Sequential(nn::Linear(w, w), nn::ReLU(), nn::Linear(w, part_joints * 6)));
  quantizer = register_module("quantizer", VectorQuantizer(config));
}

torch::Tensor VqvaeImpl::encode(const torch::Tensor& x, const torch::Tensor& sparse) {
  const int64_t B = x.size(0), N = x.size(1);
  TORCH_CHECK(x.numel() == B * N * part_joints_ * 6, "vqvae: expected rotations (B, N, ", part_joints_ * 6,
              "), got ", x.sizes());
  TORCH_CHECK(sparse.numel() == B * N * sparse_joints_ * 18, "vqvae: expected sparse (B, N, ", sparse_joints_,
              ", 18), got ", sparse.sizes());
  torch::Tensor lifted = up_sparse(sparse.reshape({B * N, sparse_joints_, 18}));  // (BN, J, 18)
  torch::Tensor joined = torch::cat({x.reshape({B * N, part_joints_, 6}), lifted}, -1);
  torch::Tensor hidden = encoder_(emb(joined.reshape({B, N, part_joints_ * 24})));
  return quant_emb(hidden);
}

QuantizerOutput VqvaeImpl::quantize(const torch::Tensor& z) { return quantizer(z); }

torch::Tensor VqvaeImpl::decode(const torch::Tensor& zq) {
  return reg_body->forward(decoder_(post_quant_emb(zq)));
}

VqvaeOutput VqvaeImpl::forward(const torch::Tensor& x, const torch::Tensor& sparse) {
  VqvaeOutput out;
  out.z = encode(x, sparse);
  QuantizerOutput q = quantize(out.z);
  out.zq = q.zq;
  out.vq_loss = q.commitment.mean();
  out.contrastive_loss = q.contrastive;
  out.indices = q.indices;
  out.reconstruction = decode(q.zq);
  return out;
}

}  // namespace sage::model
