#pragma once
// Training checkpoints: the weights of the modules a stage changes, the optimizer state, the
// random generator states (torch's CPU generator and, when training there, the CUDA one) and a
// JSON record of where the loop stands (epoch, step, the window sampler's state, the history),
// in one torch archive written atomically, so that an interrupted run resumes bit for bit.
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <string>
#include <utility>
#include <vector>

namespace sage::train {

// Modules by the name their tensors carry in the checkpoint ("vqvae_upper", ...).
using NamedModules = std::vector<std::pair<std::string, torch::nn::Module*>>;

void save_checkpoint(const std::string& path, const NamedModules& modules, torch::optim::Optimizer& optimizer,
                     const torch::Device& device, const nlohmann::json& info);

// The JSON record alone (to rebuild the right optimizer before loading the rest).
nlohmann::json read_checkpoint_info(const std::string& path);

// Restores weights (strict: every tensor of `modules`), the optimizer and the generators.
void load_checkpoint(const std::string& path, const NamedModules& modules, torch::optim::Optimizer& optimizer,
                     const torch::Device& device);

}  // namespace sage::train
