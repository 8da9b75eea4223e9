#pragma once
// The ranks of a data-parallel run as one c10d process group: a TCPStore on rank 0 (at
// MASTER_ADDR:MASTER_PORT) for the rendezvous and the checks, Gloo for the collectives on the
// CPU, NCCL for CUDA tensors where the build has it. Gradients are averaged by bucketed
// all-reduce of flattened tensors after the backward pass (not c10d's Reducer: its autograd
// hooks expect DDP's Python-side driver, and the stages' loss terms travel in the same
// collective). A collective that fails names the rank that died or stopped answering.
#include <torch/csrc/distributed/c10d/ProcessGroup.hpp>
#include <torch/csrc/distributed/c10d/Store.hpp>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include <atomic>
#include <chrono>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "dist/world.h"

namespace sage::dist {

class Group {
 public:
  // Joins the world (every rank must): fails naming MASTER_PORT when rank 0 cannot listen there,
  // and, after `timeout`, the ranks that never joined. `device`: "cpu" or "cuda[:N]".
  Group(const World& world, const std::string& device, std::chrono::milliseconds timeout);
  ~Group();
  Group(const Group&) = delete;
  Group& operator=(const Group&) = delete;

  int rank() const { return world_.rank; }
  int size() const { return world_.size; }
  const World& world() const { return world_; }
  // Rank 0: the one that writes checkpoints, logs and curves.
  bool leads() const { return world_.rank == 0; }

  // Sums every tensor over the ranks in place, in buckets of about `bucket_bytes` of one dtype
  // and device flattened into one tensor each. `what` names the step for errors.
  void all_reduce_sum(const std::vector<torch::Tensor>& tensors, const std::string& what);
  // Every rank's rows of `local` in rank order, this rank's at rows [offset, offset + its rows)
  // of `total`: differentiable, the gradient of this rank's rows being the sum over the ranks of
  // the gradients of the gathered tensor's rows there (an all-gather whose backward is a
  // reduce-scatter). Every rank must call it, and run its backward, at the same point.
  torch::Tensor gather_rows(const torch::Tensor& local, int64_t offset, int64_t total,
                            const std::string& what);
  // Rank 0's values of `tensors` on every rank, in place (bucketed as above).
  void broadcast(const std::vector<torch::Tensor>& tensors, const std::string& what);
  void barrier(const std::string& what);
  // Fails on every rank, naming the first field that differs, unless every rank passed the same
  // `document` (the resolved configuration) under `what`.
  void require_same(const std::string& what, const nlohmann::json& document);
  // Wall seconds spent in all_reduce_sum since the group started (for the benchmark).
  double reduce_seconds() const { return reduce_seconds_; }

  static constexpr int64_t bucket_bytes = 25 << 20;  // DDP's default bucket cap

 private:
  [[noreturn]] void fail_collective(const std::string& what, const std::string& error);
  template <class Launch>
  void bucketed(const std::vector<torch::Tensor>& tensors, const std::string& what, Launch launch);

  World world_;
  std::chrono::milliseconds timeout_;
  c10::intrusive_ptr<c10d::Store> store_;
  c10::intrusive_ptr<c10d::ProcessGroup> group_;
  // A second store client beats every half second under "beat/<rank>", so that a rank whose
  // collective fails can tell which ranks are gone.
  c10::intrusive_ptr<c10d::Store> beat_store_;
  // Joined on destruction, also when the constructor fails after starting it.
  struct Beating {
    std::atomic<bool> stop{false};
    std::thread thread;
    ~Beating() {
      stop.store(true);
      if (thread.joinable()) thread.join();
    }
  } beating_;
  int64_t checks_ = 0;
  double reduce_seconds_ = 0;
};

}  // namespace sage::dist
