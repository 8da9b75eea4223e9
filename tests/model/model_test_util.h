#pragma once
// Shared by the model tests: a tiny configuration (same architecture, small sizes) and
// random weights large enough that every layer matters.
#include <torch/torch.h>

#include <cmath>
#include <map>
#include <string>

#include "data/features.h"
#include "engine/config.h"
#include "engine/stream.h"
#include "model/state_dict.h"
#include "tensor_test_util.h"

namespace sage::test {

inline engine::ModelConfig tiny_model_config() {
  return engine::parse_model_config(R"({
    "name": "tiny",
    "model": {
      "vqvae": {"width": 32, "heads": 4, "encoder_layers": 2, "decoder_layers": 2,
                "latent_dim": 48, "codebooks": 4, "codebook_size": 16, "max_length": 64},
      "diffusion": {"width": 64, "heads": 4, "upper_layers": 2, "lower_layers": 2,
                    "timestep_frequencies": 32},
      "decoder": {"width": 32, "heads": 4, "layers": 2, "condition_dim": 24, "max_length": 64},
      "refiner": {"hidden": 32, "layers": 2}
    }})",
                                    "tiny config");
}

// Parameters ~ N(0, 1/fan_in) (LayerNorm weights around 1, biases and codebooks ~ N(0, 0.1^2)
// and N(0, 0.5^2)); buffers other than the sine tables uniform in [0, 0.05).
inline void randomize_weights(torch::nn::Module& module, uint64_t seed) {
  torch::manual_seed(seed);
  torch::NoGradGuard no_grad;
  for (auto& p : module.named_parameters()) {
    torch::Tensor& t = p.value();
    const std::string& name = p.key();
    if (name.find("embeddings.") != std::string::npos) {
      t.copy_(torch::randn_like(t) * 0.5);
    } else if (t.dim() >= 2) {
      t.copy_(torch::randn_like(t) / std::sqrt(double(t.numel() / t.size(0))));
    } else if (name.find("ln") != std::string::npos && name.find("weight") != std::string::npos) {
      t.copy_(1 + 0.1 * torch::randn_like(t));
    } else {
      t.copy_(0.1 * torch::randn_like(t));
    }
  }
  for (auto& b : module.named_buffers())
    if (b.key().find(".pe") == std::string::npos) b.value().copy_(torch::rand_like(b.value()) * 0.05);
}

inline std::map<std::string, torch::Tensor> state_map(const torch::nn::Module& module) {
  std::map<std::string, torch::Tensor> out;
  for (const auto& [name, tensor] : model::named_state(module)) out[name] = tensor.detach().contiguous();
  return out;
}

// The engine's stream (engine/stream.h) frame by frame over sparse (T, S*18) feature-major:
// (T, motion_dim), each frame as the stream gives it.
inline torch::Tensor stream_frames(engine::Stream& stream, const torch::Tensor& sparse, int64_t motion_dim) {
  const torch::Tensor joints = data::sparse_to_joint_major(sparse.to(torch::kFloat)).contiguous();
  torch::Tensor out = torch::empty({sparse.size(0), motion_dim});
  for (int64_t t = 0; t < sparse.size(0); ++t)
    stream.push(joints[t].data_ptr<float>(), out[t].data_ptr<float>());
  return out;
}

}  // namespace sage::test
