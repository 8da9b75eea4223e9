#pragma once
// One rank's share of a data-parallel step's global batch, as the modules' random draws and
// batch statistics see it. Rank r computes rows [offset, offset + local) of a global batch of
// `global` rows. While a BatchShardScope is alive on a thread, every random draw over the batch
// (dropout masks, diffusion noise, timesteps and condition masks, initial latents, joint masks,
// input noise) draws the whole batch's rows from its generator, as one process would, and keeps
// this rank's: the ranks' generators stay in step with each other and with one process's, and
// each rank's rows get the values one process gives them. Statistics the forward pass takes over
// the whole batch (the VQ-VAE's codebook usage, entry restarts and contrastive term) see every
// rank's rows through `gather_batch_rows`. Without a scope (one process) everything is as before.
#include <torch/torch.h>

#include <functional>

namespace sage::model {

struct BatchShard {
  int64_t offset = 0, local = 0, global = 0;
  // Every rank's rows of `x` (first dimension local * k, sample-major) in rank order, global * k
  // rows; gradients flow back to each rank's own rows, summed over the ranks. Null where no
  // forward pass needs it (validation, which trains nothing).
  std::function<torch::Tensor(const torch::Tensor& x)> gather_rows;
};

// The innermost scope's shard on this thread, or null.
const BatchShard* current_batch_shard();

class BatchShardScope {
 public:
  explicit BatchShardScope(BatchShard shard);
  ~BatchShardScope();
  BatchShardScope(const BatchShardScope&) = delete;
  BatchShardScope& operator=(const BatchShardScope&) = delete;

 private:
  BatchShard shard_;
  const BatchShard* previous_;
};

// `draw(sizes)` for a tensor whose first dimension is the batch: in a scope, `draw` of the whole
// batch's sizes, narrowed to this rank's rows (sizes[0] must be the scope's `local`).
torch::Tensor draw_batch_rows(at::IntArrayRef sizes,
                              const std::function<torch::Tensor(at::IntArrayRef)>& draw);

// torch::dropout of `x` (batch first); in a scope its mask is drawn for the whole batch as
// torch::dropout draws it, and this rank's rows kept.
torch::Tensor batch_dropout(const torch::Tensor& x, double p, bool training);

// Every rank's rows of `x` (first dimension local * k), in rank order; `x` itself outside a scope.
torch::Tensor gather_batch_rows(const torch::Tensor& x);
// This rank's rows of `all` (first dimension global * k); `all` itself outside a scope.
torch::Tensor own_batch_rows(const torch::Tensor& all);

// nn::Dropout through batch_dropout (the same name and no state: checkpoints are unchanged).
class BatchDropoutImpl : public torch::nn::Module {
 public:
  explicit BatchDropoutImpl(double p = 0.5) : p_(p) {}
  torch::Tensor forward(const torch::Tensor& x) { return batch_dropout(x, p_, is_training()); }

 private:
  double p_;
};
TORCH_MODULE(BatchDropout);

}  // namespace sage::model
