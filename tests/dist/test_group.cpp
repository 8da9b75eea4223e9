// The torchrun environment's checks and a 2-rank Gloo group in one process (a thread a rank):
// sums and broadcasts of tensors of several dtypes, and configurations that must agree.
#include <gtest/gtest.h>

#include <cstdlib>
#include <functional>
#include <thread>

#include "dist/group.h"
#include "dist/world.h"
#include "two_ranks.h"
#include "sage/error.h"

namespace {

using sage::dist::Group;
using sage::dist::World;
using sage::test::on_two_ranks;

// Sets the variables for the scope, restoring them after.
class Environment {
 public:
  Environment(std::initializer_list<std::pair<const char*, const char*>> values) {
    for (const char* name :
         {"RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT"}) {
      const char* old = std::getenv(name);
      saved_.emplace_back(name, old ? std::optional<std::string>(old) : std::nullopt);
      unsetenv(name);
    }
    for (const auto& [name, value] : values) setenv(name, value, 1);
  }
  ~Environment() {
    for (const auto& [name, value] : saved_)
      value ? setenv(name.c_str(), value->c_str(), 1) : unsetenv(name.c_str());
  }

 private:
  std::vector<std::pair<std::string, std::optional<std::string>>> saved_;
};

std::string error_of(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const sage::Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(World, ComesFromTheTorchrunVariables) {
  {
    Environment env({});
    EXPECT_FALSE(sage::dist::world_from_environment());
  }
  Environment env({{"RANK", "3"},
                   {"WORLD_SIZE", "4"},
                   {"LOCAL_RANK", "1"},
                   {"LOCAL_WORLD_SIZE", "2"},
                   {"MASTER_ADDR", "node7"},
                   {"MASTER_PORT", "29500"}});
  const auto world = sage::dist::world_from_environment();
  ASSERT_TRUE(world);
  EXPECT_EQ(world->rank, 3);
  EXPECT_EQ(world->size, 4);
  EXPECT_EQ(world->local_rank, 1);
  EXPECT_EQ(world->local_size, 2);
  EXPECT_EQ(world->master_addr, "node7");
  EXPECT_EQ(world->master_port, 29500);
  const int cores = int(std::max(1u, std::thread::hardware_concurrency()));
  EXPECT_EQ(sage::dist::threads_per_rank(*world), std::max(1, cores / 2));
}

TEST(World, BadVariablesAreNamed) {
  auto error = [](std::initializer_list<std::pair<const char*, const char*>> values) {
    Environment env(values);
    return error_of([] { sage::dist::world_from_environment(); });
  };
  EXPECT_EQ(error({{"WORLD_SIZE", "0"}, {"RANK", "0"}, {"MASTER_PORT", "1"}}),
            "WORLD_SIZE: 0 is out of range: expected at least 1");
  EXPECT_EQ(error({{"WORLD_SIZE", "2"}, {"RANK", "2"}, {"MASTER_PORT", "1"}}),
            "RANK: 2 is out of range: expected 0 to WORLD_SIZE-1 = 1");
  EXPECT_EQ(error({{"WORLD_SIZE", "2"}, {"MASTER_PORT", "1"}}), "RANK: is not set (needed with WORLD_SIZE)");
  EXPECT_EQ(error({{"WORLD_SIZE", "-1"}}), "WORLD_SIZE: '-1' is not a whole number");
  EXPECT_EQ(error({{"WORLD_SIZE", "2"}, {"RANK", "1"}, {"MASTER_PORT", "70000"}}),
            "MASTER_PORT: 70000 is out of range: expected 1 to 65535");
  EXPECT_EQ(error({{"WORLD_SIZE", "2"}, {"RANK", "1"}, {"LOCAL_WORLD_SIZE", "3"}, {"MASTER_PORT", "1"}}),
            "LOCAL_WORLD_SIZE: 3 is out of range: expected 1 to WORLD_SIZE");
}

TEST(Group, SumsAndBroadcastsTensorsOfEveryDtype) {
  on_two_ranks([](Group& group) {
    const double r = group.rank();
    std::vector<torch::Tensor> tensors{torch::full({3, 2}, 1.0 + r),
                                       torch::full({5}, 10.0 * (r + 1), torch::kDouble),
                                       torch::arange(4, torch::kFloat) * (r + 1), torch::Tensor()};
    group.all_reduce_sum(tensors, "test");
    EXPECT_TRUE(torch::equal(tensors[0], torch::full({3, 2}, 3.0)));
    EXPECT_TRUE(torch::equal(tensors[1], torch::full({5}, 30.0, torch::kDouble)));
    EXPECT_TRUE(torch::equal(tensors[2], torch::arange(4, torch::kFloat) * 3));
    EXPECT_GT(group.reduce_seconds(), 0.0);
    torch::Tensor mine = torch::full({7}, r);
    group.broadcast({mine}, "test");
    EXPECT_TRUE(torch::equal(mine, torch::zeros({7})));
    group.barrier("test");
  });
}

TEST(Group, RanksOfOtherConfigurationsFailNamingTheField) {
  std::vector<std::string> errors(2);
  on_two_ranks([&](Group& group) {
    nlohmann::json doc = {{"train", {{"seed", 7}, {"vqvae", {{"lr", 0.001}}}}}};
    group.require_same("configuration", doc);  // the same: passes
    doc["train"]["vqvae"]["lr"] = group.rank() == 0 ? 0.001 : 0.002;
    errors[size_t(group.rank())] = error_of([&] { group.require_same("configuration", doc); });
  });
  for (const auto& error : errors)
    EXPECT_EQ(error,
              "configuration: rank 1's train.vqvae.lr differs from rank 0's: every rank must run the same "
              "command (check --set, --config, --seed and the run folder)");
}

}  // namespace
