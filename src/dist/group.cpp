#include "dist/group.h"

#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#ifdef SAGE_WITH_NCCL
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif

#include <cstdlib>
#include <map>

#include "sage/error.h"

namespace sage::dist {

namespace {

using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

std::vector<uint8_t> bytes_of(const std::string& text) { return {text.begin(), text.end()}; }
std::string text_of(const std::vector<uint8_t>& bytes) { return {bytes.begin(), bytes.end()}; }

std::string error_text(const std::exception& e) {
  if (const auto* c10 = dynamic_cast<const c10::Error*>(&e)) return c10->what_without_backtrace();
  return e.what();
}

c10::intrusive_ptr<c10d::Store> connect(const World& world, bool server, std::chrono::milliseconds timeout) {
  c10d::TCPStoreOptions options;
  options.port = uint16_t(world.master_port);
  options.isServer = server;
  options.numWorkers = size_t(world.size);
  options.waitWorkers = false;
  options.timeout = timeout;
  return c10::make_intrusive<c10d::TCPStore>(world.master_addr, options);
}

// The first path where `b` differs from `a` ("train.vqvae.lr"), or empty.
std::string first_difference(const json& a, const json& b) {
  const json patch = json::diff(a, b);
  if (patch.empty()) return "";
  std::string path = patch.front().at("path").get<std::string>();
  for (char& c : path)
    if (c == '/') c = '.';
  return path.empty() ? "(the whole document)" : path.substr(1);
}

}  // namespace

Group::Group(const World& world, const std::string& device, std::chrono::milliseconds timeout)
    : world_(world), timeout_(timeout) {
  const std::string at = world.master_addr + ":" + std::to_string(world.master_port);
  try {
    store_ = connect(world, world.rank == 0, timeout);
  } catch (const std::exception& e) {
    if (world.rank == 0)
      fail("MASTER_PORT", "rank 0 cannot listen on " + at + " (is the port in use?): " + error_text(e));
    fail("MASTER_ADDR", "rank " + std::to_string(world.rank) + " cannot reach rank 0's store at " + at +
                            " within " + std::to_string(timeout.count() / 1000) + " s: " + error_text(e));
  }
  beat_store_ = connect(world, false, timeout);
  beating_.thread = std::thread([this] {
    const std::string key = "beat/" + std::to_string(world_.rank);
    for (int64_t n = 0; !beating_.stop.load(); ++n) {
      try {
        beat_store_->set(key, bytes_of(std::to_string(n)));
      } catch (const std::exception&) {
        return;  // the store is gone (rank 0 stopped): the next collective says so
      }
      for (int i = 0; i < 10 && !beating_.stop.load(); ++i)
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
  try {
    if (device.rfind("cuda", 0) == 0) {
#ifdef SAGE_WITH_NCCL
      auto options = c10d::ProcessGroupNCCL::Options::create();
      options->timeout = timeout;
      group_ = c10::make_intrusive<c10d::ProcessGroupNCCL>(store_, world.rank, world.size, options);
#else
      fail("--device", "'" + device + "' in a run of " + std::to_string(world.size) +
                           " ranks needs NCCL, which this build has not (a CPU LibTorch): use --device cpu");
#endif
    } else {
      auto options = c10d::ProcessGroupGloo::Options::create(timeout);
      const char* interface = std::getenv("GLOO_SOCKET_IFNAME");
      if (interface && *interface)
        options->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(interface));
      else if (world.master_addr == "127.0.0.1" || world.master_addr == "localhost")
        options->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
      else
        options->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
      options->threads = 2;
      group_ = c10::make_intrusive<c10d::ProcessGroupGloo>(store_, world.rank, world.size, options);
    }
  } catch (const sage::Error&) {
    throw;
  } catch (const std::exception& e) {
    std::string missing;
    try {
      for (int r = 0; r < world.size; ++r)
        if (!store_->check({"beat/" + std::to_string(r)}))
          missing += (missing.empty() ? "" : ", ") + std::to_string(r);
    } catch (const std::exception&) {
      missing = "0";
    }
    if (!missing.empty())
      fail("rank " + missing,
           "did not join the world of " + std::to_string(world.size) + " ranks at " + at + " within " +
               std::to_string(timeout.count() / 1000) +
               " s (is it started, with the same MASTER_ADDR and MASTER_PORT?): " + error_text(e));
    fail_collective("joining the world of " + std::to_string(world.size) + " ranks", error_text(e));
  }
}

Group::~Group() = default;

void Group::fail_collective(const std::string& what, const std::string& error) {
  // Ranks whose beat stands still for a few of their beat periods are gone.
  std::vector<std::string> keys;
  for (int r = 0; r < world_.size; ++r) keys.push_back("beat/" + std::to_string(r));
  std::string gone;
  try {
    auto beats = [&] {
      std::map<int, std::string> out;
      for (int r = 0; r < world_.size; ++r)
        out[r] = store_->check({keys[size_t(r)]}) ? text_of(store_->get(keys[size_t(r)])) : "";
      return out;
    };
    const auto before = beats();
    std::this_thread::sleep_for(std::chrono::milliseconds(2000));
    const auto after = beats();
    for (int r = 0; r < world_.size; ++r)
      if (r != world_.rank && before.at(r) == after.at(r))
        gone += (gone.empty() ? "" : ", ") + std::to_string(r);
    if (!gone.empty()) gone = "rank " + gone;
  } catch (const std::exception&) {
    gone = "rank 0";  // it holds the store, which no longer answers
  }
  if (gone.empty()) gone = "a rank";
  fail(gone, "stopped answering (" + what + " on rank " + std::to_string(world_.rank) +
                 "): the run stops; continue it from its last checkpoint with --resume (" + error + ")");
}

template <class Launch>
void Group::bucketed(const std::vector<torch::Tensor>& tensors, const std::string& what, Launch launch) {
  // Consecutive tensors of one dtype and device share a bucket up to bucket_bytes.
  std::vector<std::vector<torch::Tensor>> buckets;
  int64_t bytes = 0;
  for (const auto& t : tensors) {
    if (!t.defined()) continue;
    const bool fits = !buckets.empty() && buckets.back().front().dtype() == t.dtype() &&
                      buckets.back().front().device() == t.device() &&
                      bytes + int64_t(t.nbytes()) <= bucket_bytes;
    if (!fits) {
      buckets.emplace_back();
      bytes = 0;
    }
    buckets.back().push_back(t);
    bytes += int64_t(t.nbytes());
  }
  std::vector<torch::Tensor> flat;
  std::vector<c10::intrusive_ptr<c10d::Work>> works;
  try {
    for (const auto& bucket : buckets) {
      std::vector<torch::Tensor> views;
      for (const auto& t : bucket) views.push_back(t.detach().reshape({-1}));
      std::vector<torch::Tensor> one{torch::cat(views)};
      works.push_back(launch(one));
      flat.push_back(one.front());
    }
    for (auto& work : works) work->wait(timeout_);
  } catch (const std::exception& e) {
    fail_collective(what, error_text(e));
  }
  torch::NoGradGuard no_grad;
  for (size_t b = 0; b < buckets.size(); ++b) {
    int64_t offset = 0;
    for (auto& t : buckets[b]) {
      t.copy_(flat[b].narrow(0, offset, t.numel()).view_as(t));
      offset += t.numel();
    }
  }
}

void Group::all_reduce_sum(const std::vector<torch::Tensor>& tensors, const std::string& what) {
  const auto started = Clock::now();
  bucketed(tensors, what, [&](std::vector<torch::Tensor>& one) {
    c10d::AllreduceOptions options;
    options.reduceOp = c10d::ReduceOp::SUM;
    return group_->allreduce(one, options);
  });
  reduce_seconds_ += std::chrono::duration<double>(Clock::now() - started).count();
}

namespace {

// The gathered rows: every rank's placed at its offset in zeros, then summed (exact: each value
// meets only zeros). The backward sums the gradients over the ranks and keeps this rank's rows.
struct GatherRows : torch::autograd::Function<GatherRows> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& local,
                               int64_t offset, int64_t total, Group* group, const std::string& what) {
    ctx->saved_data["offset"] = offset;
    ctx->saved_data["rows"] = local.size(0);
    ctx->saved_data["group"] = reinterpret_cast<int64_t>(group);
    ctx->saved_data["what"] = what;
    std::vector<int64_t> sizes(local.sizes().begin(), local.sizes().end());
    sizes[0] = total;
    torch::Tensor all = torch::zeros(sizes, local.options());
    all.narrow(0, offset, local.size(0)).copy_(local);
    group->all_reduce_sum({all}, what);
    return all;
  }
  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    auto* group = reinterpret_cast<Group*>(ctx->saved_data["group"].toInt());
    torch::Tensor grad = grads[0].contiguous().clone();
    group->all_reduce_sum({grad}, ctx->saved_data["what"].toStringRef() + " (backward)");
    return {grad.narrow(0, ctx->saved_data["offset"].toInt(), ctx->saved_data["rows"].toInt()),
            torch::Tensor(), torch::Tensor(), torch::Tensor(), torch::Tensor()};
  }
};

}  // namespace

torch::Tensor Group::gather_rows(const torch::Tensor& local, int64_t offset, int64_t total,
                                 const std::string& what) {
  TORCH_CHECK(offset >= 0 && offset + local.size(0) <= total, "gather_rows: rows [", offset, ", ",
              offset + local.size(0), ") outside ", total);
  return GatherRows::apply(local, offset, total, this, what);
}

void Group::broadcast(const std::vector<torch::Tensor>& tensors, const std::string& what) {
  bucketed(tensors, what, [&](std::vector<torch::Tensor>& one) {
    c10d::BroadcastOptions options;
    options.rootRank = 0;
    return group_->broadcast(one, options);
  });
}

void Group::barrier(const std::string& what) {
  try {
    // Gloo's barrier waits on the CPU, whatever the device.
    group_->barrier(c10d::BarrierOptions())->wait(timeout_);
  } catch (const std::exception& e) {
    fail_collective(what, error_text(e));
  }
}

void Group::require_same(const std::string& what, const json& document) {
  // Every rank posts its document; every rank compares its own with rank 0's and posts the
  // verdict; then every rank reads all verdicts, so that all fail together, naming the field.
  const std::string prefix = "check" + std::to_string(checks_++) + "/";
  const std::string mine = document.dump();
  try {
    store_->set(prefix + "doc/" + std::to_string(world_.rank), bytes_of(mine));
    const std::string first = world_.rank == 0 ? mine : text_of(store_->get(prefix + "doc/0"));
    const std::string verdict = first == mine ? "" : first_difference(json::parse(first), document);
    store_->set(prefix + "verdict/" + std::to_string(world_.rank), bytes_of(verdict));
    for (int r = 1; r < world_.size; ++r) {
      const std::string field = text_of(store_->get(prefix + "verdict/" + std::to_string(r)));
      if (!field.empty())
        fail(what, "rank " + std::to_string(r) + "'s " + field +
                       " differs from rank 0's: every rank must run " +
                       "the same command (check --set, --config, --seed and the run folder)");
    }
  } catch (const sage::Error&) {
    throw;
  } catch (const std::exception& e) {
    fail_collective("comparing the " + what, error_text(e));
  }
}

}  // namespace sage::dist
