#pragma once
// State dicts of any torch::nn::Module, named and ordered exactly as PyTorch's
// Module.state_dict() (per module: its parameters, then its buffers, then its children in
// registration order), and a strict loader with one error listing every mismatch.
#include <torch/nn/module.h>

#include <string>
#include <utility>
#include <vector>

namespace sage::model {

using NamedTensors = std::vector<std::pair<std::string, torch::Tensor>>;

// Parameters and buffers of `module` and its descendants ("blocks.0.ln1.weight"), state-dict
// order. The tensors are the module's own (not copies).
NamedTensors named_state(const torch::nn::Module& module);

// Copies `values` into the module's parameters and buffers (converted to their dtype and
// device) under NoGradGuard. Strict: missing, unexpected or mis-shaped keys fail with one
// sage::Error "<where>: state dict does not match the model: ..." naming the first few of each
// and their counts, before anything is copied.
void load_state_dict(torch::nn::Module& module, const NamedTensors& values, const std::string& where);
// True when `values` holds exactly the module's keys, each of its shape (load_state_dict would take it).
bool state_dict_matches(const torch::nn::Module& module, const NamedTensors& values);

// What a network of another depth can take from `values` (e.g. 3 DiT blocks where `values` holds
// 4): when every name the two share has the same shape in both, copies those tensors (under
// NoGradGuard) and returns how many; when any shared name has another shape (another width),
// copies nothing and returns 0. The module's other tensors keep their values.
int64_t load_shared_state(torch::nn::Module& module, const NamedTensors& values);

}  // namespace sage::model
