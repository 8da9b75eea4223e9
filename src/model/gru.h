#pragma once
// A GRU as torch::nn::GRU computes it (batch_first, no dropout; PyTorch's gate order r, z, n and
// n = tanh(W_in x + b_in + r * (W_hn h + b_hn))), for float32 CPU tensors, with its own
// backward through time.
//
// Why: LibTorch's CPU GRU runs each time step as a handful of operators, every one an autograd
// node; at the refiner's batch of one 500-frame crop the training step is dominated by those
// nodes, not by arithmetic. Here each layer is one autograd node: the input projection of all
// frames is one product, the recurrence runs step by step on raw buffers with the gate
// activations kept, and the backward accumulates the weight gradients of all steps as one
// product each at the end.
#include <torch/torch.h>

#include <utility>

namespace sage::model {

// Whether gru_forward handles these tensors (float32 on the CPU); otherwise use the module.
bool gru_forward_supports(const torch::Tensor& x);

// x (B, T, I), h0 (layers, B, H) or undefined for zeros -> output of the last layer (B, T, H)
// and the final hidden states (layers, B, H). Gradients flow to x, h0 and the module's
// parameters, as through `gru`'s own forward.
std::pair<torch::Tensor, torch::Tensor> gru_forward(torch::nn::GRUImpl& gru, const torch::Tensor& x,
                                                    const torch::Tensor& h0);

}  // namespace sage::model
