#pragma once
// Between the LibTorch modules and the inference engine (engine/model.h): the modules export
// their weights by their state-dict names, and tensors go in and out of the engine's networks.
// The modules' CPU inference (SageModelImpl with an engine backend: the refiner's training
// input, the parity tests) and the frozen networks of a training stage run on the engine through
// here; `sage infer`, `sage eval` and Python build the engine from the model file instead
// (eval/inference.h).
#include <torch/torch.h>

#include <memory>

#include "engine/model.h"
#include "model/sage_model.h"

namespace sage::model {

// Every float tensor of `module`'s state dict (parameters and buffers), as float32 CPU copies.
engine::Weights engine_weights(const torch::nn::Module& module);

// The engine's copy of `model` on `backend`.
std::shared_ptr<const engine::Model> engine_model(const SageModelImpl& model, engine::Backend backend);

// A diffusion model's DDIM sampling on the engine: sparse (B, N, S, 18) joint-major, start
// (B, N/2, D), upper latents (B, N/2, D) for the lower model. The result is on start's device.
// `step_noise` draws the DDIM step noise when eta > 0.
torch::Tensor engine_sample(const engine::Diffusion& diffusion, const torch::Tensor& sparse,
                            const torch::Tensor& start, const torch::Tensor& upper = {},
                            engine::NormalSource* step_noise = nullptr, int threads = 1);

// The engine's predict over windows (B, N, S, 18) from the starting latents (B, N/2, D): the
// sampled latents and all frames' decoder motion, as SageModelImpl::predict_windows.
WindowPrediction engine_predict(const engine::Model& model, const torch::Tensor& windows,
                                const torch::Tensor& upper_start, const torch::Tensor& lower_start,
                                engine::NormalSource* step_noise, int threads,
                                engine::StageSeconds* seconds = nullptr);

// The engine's refiner over x (B, T, 132) from `hidden` (layers, B, H), undefined for zeros.
RefinerOutput engine_refine(const engine::Refiner& refiner, const torch::Tensor& x,
                            const torch::Tensor& hidden, int threads);

}  // namespace sage::model
