#include "model/batch_shard.h"

#include <vector>

namespace sage::model {

namespace {

thread_local const BatchShard* innermost = nullptr;

std::vector<int64_t> whole_batch(at::IntArrayRef sizes, const BatchShard& shard, const char* what) {
  TORCH_CHECK(!sizes.empty() && sizes[0] == shard.local, what, ": expected this rank's ", shard.local,
              " batch rows first, got ", sizes);
  std::vector<int64_t> whole(sizes.begin(), sizes.end());
  whole[0] = shard.global;
  return whole;
}

// Rows per sample of a tensor of `rows` rows over `samples` samples.
int64_t rows_per_sample(int64_t rows, int64_t samples, const char* what) {
  TORCH_CHECK(samples > 0 && rows % samples == 0, what, ": ", rows, " rows are not whole samples of ",
              samples);
  return rows / samples;
}

}  // namespace

const BatchShard* current_batch_shard() { return innermost; }

BatchShardScope::BatchShardScope(BatchShard shard) : shard_(std::move(shard)), previous_(innermost) {
  innermost = &shard_;
}

BatchShardScope::~BatchShardScope() { innermost = previous_; }

torch::Tensor draw_batch_rows(at::IntArrayRef sizes,
                              const std::function<torch::Tensor(at::IntArrayRef)>& draw) {
  const BatchShard* shard = innermost;
  if (!shard) return draw(sizes);
  return draw(whole_batch(sizes, *shard, "random draw over a batch")).narrow(0, shard->offset, shard->local);
}

torch::Tensor batch_dropout(const torch::Tensor& x, double p, bool training) {
  const BatchShard* shard = innermost;
  if (!shard || !training || p == 0 || x.numel() == 0) return torch::dropout(x, p, training);
  if (p == 1) return x * torch::zeros({}, x.options());
  // torch::dropout on the CPU: a contiguous tensor the shape of x (whatever x's strides) filled
  // with Bernoulli(1 - p), divided by 1 - p; here the whole batch's, of which this rank's rows.
  torch::Tensor noise = torch::empty(whole_batch(x.sizes(), *shard, "dropout"), x.options());
  noise.bernoulli_(1 - p);
  noise.div_(1 - p);
  return x * noise.narrow(0, shard->offset, shard->local);
}

torch::Tensor gather_batch_rows(const torch::Tensor& x) {
  const BatchShard* shard = innermost;
  if (!shard) return x;
  TORCH_CHECK(shard->gather_rows, "a batch statistic over a shard needs the ranks' rows (no gather here)");
  rows_per_sample(x.size(0), shard->local, "gathering a batch");
  return shard->gather_rows(x);
}

torch::Tensor own_batch_rows(const torch::Tensor& all) {
  const BatchShard* shard = innermost;
  if (!shard) return all;
  const int64_t k = rows_per_sample(all.size(0), shard->global, "this rank's rows");
  return all.narrow(0, shard->offset * k, shard->local * k);
}

}  // namespace sage::model
