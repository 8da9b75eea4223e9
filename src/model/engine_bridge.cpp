#include "model/engine_bridge.h"

namespace sage::model {

engine::Weights engine_weights(const torch::nn::Module& module) {
  engine::Weights weights("model");
  auto add = [&](const std::string& name, const torch::Tensor& t) {
    if (!t.defined() || !t.is_floating_point()) return;
    torch::Tensor cpu = t.detach().to(torch::kCPU, torch::kFloat).contiguous();
    const float* p = cpu.data_ptr<float>();
    weights.add(name, {cpu.sizes().vec(), std::vector<float>(p, p + cpu.numel())});
  };
  for (const auto& item : module.named_parameters()) add(item.key(), item.value());
  for (const auto& item : module.named_buffers()) add(item.key(), item.value());
  return weights;
}

std::shared_ptr<const engine::Model> engine_model(const SageModelImpl& model, engine::Backend backend) {
  return std::make_shared<const engine::Model>(model.config(), engine_weights(model), backend);
}

namespace {

torch::Tensor cpu_float(const torch::Tensor& t) {
  return t.detach().to(torch::kCPU, torch::kFloat).contiguous();
}

}  // namespace

torch::Tensor engine_sample(const engine::Diffusion& diffusion, const torch::Tensor& sparse,
                            const torch::Tensor& start, const torch::Tensor& upper,
                            engine::NormalSource* step_noise, int threads) {
  torch::Tensor s = cpu_float(sparse), x = cpu_float(start).clone();
  torch::Tensor u = upper.defined() ? cpu_float(upper) : upper;
  diffusion.sample(s.data_ptr<float>(), s.size(0), u.defined() ? u.data_ptr<float>() : nullptr,
                   x.data_ptr<float>(), step_noise, threads);
  return x.to(start.device());
}

WindowPrediction engine_predict(const engine::Model& model, const torch::Tensor& windows,
                                const torch::Tensor& upper_start, const torch::Tensor& lower_start,
                                engine::NormalSource* step_noise, int threads,
                                engine::StageSeconds* seconds) {
  torch::Tensor w = cpu_float(windows);
  WindowPrediction out;
  out.upper_latent = cpu_float(upper_start).clone();
  out.lower_latent = cpu_float(lower_start).clone();
  const int64_t B = w.size(0), N = w.size(1);
  out.motion = torch::empty({B, N, model.config().motion_dim()});
  model.predict(w.data_ptr<float>(), B, out.upper_latent.data_ptr<float>(),
                out.lower_latent.data_ptr<float>(), out.motion.data_ptr<float>(), /*last_only=*/false,
                step_noise, threads, seconds);
  return out;
}

RefinerOutput engine_refine(const engine::Refiner& refiner, const torch::Tensor& x,
                            const torch::Tensor& hidden, int threads) {
  torch::Tensor input = cpu_float(x);
  const int64_t B = input.size(0), T = input.size(1), L = refiner.layers(), H = refiner.hidden();
  // Per sequence, the engine's state is (layers, H): batch-major here, (layers, B, H) outside.
  torch::Tensor state =
      hidden.defined() ? cpu_float(hidden).permute({1, 0, 2}).contiguous() : torch::zeros({B, L, H});
  torch::Tensor refined = torch::empty_like(input);
  for (int64_t b = 0; b < B; ++b)
    refiner.forward(input[b].data_ptr<float>(), T, state[b].data_ptr<float>(), refined[b].data_ptr<float>(),
                    threads);
  return {refined.to(x.device()), state.permute({1, 0, 2}).contiguous().to(x.device())};
}

}  // namespace sage::model
