#pragma once
// The disentangled VQ-VAE of one body part (SAGE.md section 3): names as in the released
// checkpoints (emb, up_sparse, encoder_stacks.0, quant_emb, post_quant_emb, decoder_stacks.0,
// reg_body, quantizer.{embed_prob, embeddings.N}).
#include <torch/torch.h>

#include "engine/config.h"
#include "model/transformer_stack.h"

namespace sage::model {

struct QuantizerOutput {
  torch::Tensor zq;           // (B, T, D) straight-through quantized latent
  torch::Tensor commitment;   // (B, T) per position: mean (sg(zq)-z)^2 + beta mean (zq-sg(z))^2
  torch::Tensor contrastive;  // scalar, 0 outside training
  torch::Tensor indices;      // (B, T, codebooks) int64
};

// Product quantizer: chunk c of z goes to codebook c (nearest entry by L2). In training, as
// released, every forward also updates the usage EMA `embed_prob`, pulls rarely used entries
// onto their closest batch feature and adds a contrastive term (codebooks 0 and 1).
class VectorQuantizerImpl : public torch::nn::Module {
 public:
  explicit VectorQuantizerImpl(const engine::VqvaeConfig& config);
  QuantizerOutput forward(const torch::Tensor& z);
  // Entries for given indices (B, T, codebooks) -> (B, T, D).
  torch::Tensor lookup(const torch::Tensor& indices);
  // The usage EMA `embed_prob` (codebook_size, codebooks).
  const torch::Tensor& usage() const { return embed_prob; }

  torch::nn::Embedding codebook(int64_t i) {
    return torch::nn::Embedding(embeddings->ptr<torch::nn::EmbeddingImpl>(i));
  }
  // Similarities -||f - e||^2 of features (M, d) to the entries of codebook i, (M, entries).
  torch::Tensor similarity(const torch::Tensor& features, int64_t i);
  // Contrastive logits of one codebook's similarities (M, entries): per entry
  // [mean of its nearest max(1, M / total entries), its farthest M/2] / temperature.
  torch::Tensor contrastive_logits(const torch::Tensor& similarities) const;

 private:
  torch::Tensor embed_prob;  // (codebook_size, codebooks) usage EMA
  torch::nn::ModuleList embeddings{nullptr};
  void update_codebooks(const std::vector<torch::Tensor>& features,
                        const std::vector<torch::Tensor>& similarities,
                        const std::vector<torch::Tensor>& assignments);
  engine::VqvaeConfig config_;
};
TORCH_MODULE(VectorQuantizer);

struct VqvaeOutput {
  torch::Tensor reconstruction;    // (B, N, J*6)
  torch::Tensor z;                 // (B, N/2, D) before quantization
  torch::Tensor zq;                // (B, N/2, D)
  torch::Tensor vq_loss;           // scalar: mean commitment loss
  torch::Tensor contrastive_loss;  // scalar (0 outside training); the released vq term adds it
  torch::Tensor indices;           // (B, N/2, codebooks)
};

class VqvaeImpl : public torch::nn::Module {
 public:
  VqvaeImpl(const engine::VqvaeConfig& config, int64_t part_joints, int64_t sparse_joints);

  // x: part rotations (B, N, J*6) or (B, N, J, 6); sparse: (B, N, S, 18) joint-major.
  VqvaeOutput forward(const torch::Tensor& x, const torch::Tensor& sparse);
  torch::Tensor encode(const torch::Tensor& x, const torch::Tensor& sparse);  // z (B, N/2, D)
  QuantizerOutput quantize(const torch::Tensor& z);
  torch::Tensor decode(const torch::Tensor& zq);  // (B, N/2, D) -> (B, N, J*6)

  int64_t part_joints() const { return part_joints_; }

 private:
  torch::nn::Linear emb{nullptr};
  torch::nn::Conv1d up_sparse{nullptr};
  torch::nn::ModuleList encoder_stacks{nullptr};
  torch::nn::Linear quant_emb{nullptr}, post_quant_emb{nullptr};
  torch::nn::ModuleList decoder_stacks{nullptr};
  torch::nn::Sequential reg_body{nullptr};
  VectorQuantizer quantizer{nullptr};
  int64_t part_joints_, sparse_joints_;
  TransformerStack encoder_{nullptr}, decoder_{nullptr};
};
TORCH_MODULE(Vqvae);

}  // namespace sage::model
