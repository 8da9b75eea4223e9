// Data-parallel `sage train` on localhost over Gloo: 2 ranks train every stage to the weights 1
// rank gives on the same global batch, a checkpoint moves between world sizes, a killed rank
// stops the other naming it, and bad settings fail before training.
#include <gtest/gtest.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <sstream>
#include <filesystem>
#include <thread>

#include "../train/train_fixtures.h"
#include "dist/world.h"
#include "io/model_file.h"
#include "test_util.h"
#include "train/checkpoint.h"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using sage::test::run_command;
using sage::test::TempDir;

// The tiny preset without its random terms (dropout, masks, codebook-free noise: a linear
// schedule of near-zero betas at one train step), one epoch of 4 steps per stage (2 for the
// diffusion models, to resume within), so that how a batch is split cannot change the result.
json deterministic_preset() {
  json p = sage::test::tiny_preset();
  p["model"]["vqvae"].update({{"decoder_dropout", 0.0}, {"block_dropout", 0.0}});
  p["model"]["diffusion"].update({{"condition_mask_rows", 0},
                                  {"train_steps", 1},
                                  {"inference_steps", 1},
                                  {"beta_schedule", "linear"},
                                  {"beta_start", 1e-7},
                                  {"beta_end", 1e-7},
                                  {"init_noise_sigma", 0.0}});
  p["model"]["decoder"].update({{"input_dropout", 0.0}, {"block_dropout", 0.0}});
  p["train"]["vqvae"].update({{"epochs", 1}, {"mask_probability", 0.0}});
  p["train"]["diffusion_upper"]["epochs"] = 2;
  p["train"]["diffusion_lower"]["epochs"] = 1;
  p["train"]["decoder"].update({{"epochs", 1}, {"decoder_only_epochs", 1}, {"encoded_latent_epochs", 1}});
  p["train"]["refiner"].update({{"epochs", 1}, {"milestones", json::array()}});
  p["train"]["validation"].update({{"windows", 16}, {"sequences", 1}});
  return p;
}

const std::vector<std::pair<std::string, std::string>> kStages = {
    {"vqvae-upper", "vqvae --part upper"},
    {"vqvae-lower", "vqvae --part lower"},
    {"diffusion-upper", "diffusion --part upper"},
    {"diffusion-lower", "diffusion --part lower"},
    {"decoder", "decoder"},
    {"refiner", "refiner"}};

// The difference between the tensors of two weights files: the norm of the differences over the
// norm of the first's (Adam normalises every coordinate's step, so where the gradient is
// rounding noise, as for attention's key bias, single coordinates may move apart by the
// learning rate).
double weights_difference(const std::string& a, const std::string& b) {
  const auto fa = sage::io::load_model_file(a), fb = sage::io::load_model_file(b);
  EXPECT_EQ(fa.tensors.size(), fb.tensors.size());
  double differences = 0, norms = 0;
  for (size_t i = 0; i < fa.tensors.size() && i < fb.tensors.size(); ++i) {
    EXPECT_EQ(fa.tensors[i].first, fb.tensors[i].first);
    const auto x = fa.tensors[i].second.to(torch::kDouble), y = fb.tensors[i].second.to(torch::kDouble);
    differences += (x - y).pow(2).sum().item<double>();
    norms += x.pow(2).sum().item<double>();
  }
  return std::sqrt(differences / std::max(1e-30, norms));
}

// The epochs' mean training loss in RUN/<stage>/log.jsonl.
std::vector<double> epoch_losses(const std::string& log) {
  std::vector<double> out;
  std::istringstream lines(sage::test::read_bytes(log));
  for (std::string line; std::getline(lines, line);)
    if (const json record = json::parse(line); record.contains("train_total"))  // not the refiner's start
      out.push_back(record["train_total"].get<double>());
  return out;
}

struct TrainDistributed : ::testing::Test {
  TempDir dir;
  std::string data = dir.file("data"), preset = dir.file("deterministic.json");
  void SetUp() override {
    sage::test::write_training_data(data);
    std::ofstream(preset) << deterministic_preset().dump(1);
  }
  std::string train(const std::string& args) const {
    return std::string(SAGE_BINARY) + " -q train " + args + " --data " + data + " --config " + preset;
  }
  // `env` ranks as a launcher starts them: RANK etc. set for one process.
  static std::string with_world(int rank, int size, int port) {
    return "env RANK=" + std::to_string(rank) + " WORLD_SIZE=" + std::to_string(size) +
           " LOCAL_RANK=" + std::to_string(rank) + " LOCAL_WORLD_SIZE=" + std::to_string(size) +
           " MASTER_ADDR=127.0.0.1 MASTER_PORT=" + std::to_string(port) + " ";
  }
  // A run folder holding copies of `from`'s stages listed in `stages`.
  std::string copy_run(const std::string& from, const std::string& name,
                       const std::vector<std::string>& stages) {
    const std::string to = dir.file(name);
    fs::create_directories(to);
    fs::copy_file(fs::path(from) / "config.json", fs::path(to) / "config.json");
    for (const auto& stage : stages) fs::copy(fs::path(from) / stage, fs::path(to) / stage);
    return to;
  }
  // `code` 130: stopped with a checkpoint, as by Ctrl-C.
  void expect_ok(const std::string& command, int code = 0) {
    const auto r = run_command(command);
    ASSERT_EQ(r.exit_code, code) << command << "\n" << r.out;
  }
};

TEST_F(TrainDistributed, TwoRanksTrainEveryStageAsOneRankOnTheWholeBatch) {
  const std::string one = dir.file("one");
  for (const auto& [stage, command] : kStages) expect_ok(train(command + " --run " + one));
  // Each stage on 2 ranks from the same earlier stages as the 1-rank run had.
  std::vector<std::string> before;
  for (const auto& [stage, command] : kStages) {
    const std::string two = copy_run(one, "two_" + stage, before);
    expect_ok(train(command + " --run " + two + " --nproc 2"));
    const double difference =
        weights_difference(one + "/" + stage + "/weights.sage", two + "/" + stage + "/weights.sage");
    std::printf("%s: relative difference %.3g\n", stage.c_str(), difference);
    // The VQ-VAEs' codebooks follow the batch in the forward pass (each rank's half; rank 0's
    // kept), so they follow the 1-rank run only roughly.
    const bool vqvae = stage.rfind("vqvae", 0) == 0;
    EXPECT_LT(difference, vqvae ? 0.05 : 5e-3) << stage;
    // One writer: rank 0's log holds each epoch once, with the loss of the whole batches.
    const auto losses = epoch_losses(one + "/" + stage + "/log.jsonl");
    const auto two_losses = epoch_losses(two + "/" + stage + "/log.jsonl");
    ASSERT_EQ(two_losses.size(), losses.size()) << stage;
    for (size_t i = 0; i < losses.size(); ++i)
      EXPECT_NEAR(two_losses[i], losses[i], (vqvae ? 0.25 : 2e-3) * losses[i]) << stage;
    before.push_back(stage);
  }
}

TEST_F(TrainDistributed, ACheckpointResumesOnAnotherWorldSize) {
  const std::string one = dir.file("one");
  expect_ok(train("vqvae --part upper --run " + one));
  expect_ok(train("diffusion --part upper --run " + one));  // uninterrupted, 1 rank: 2 epochs of 4 steps
  const std::string weights = "/diffusion-upper/weights.sage";
  // 2 ranks stopped mid-epoch, then 1 rank; and the reverse, stopped in the second epoch.
  const std::string a = copy_run(one, "two_then_one", {"vqvae-upper"});
  expect_ok(train("diffusion --part upper --run " + a + " --nproc 2 --stop-after-steps 3"), 130);
  ASSERT_FALSE(fs::exists(a + weights));
  expect_ok(train("diffusion --part upper --run " + a + " --resume"));
  EXPECT_LT(weights_difference(one + weights, a + weights), 5e-3);
  const std::string b = copy_run(one, "one_then_two", {"vqvae-upper"});
  expect_ok(train("diffusion --part upper --run " + b + " --stop-after-steps 5"), 130);
  ASSERT_FALSE(fs::exists(b + weights));
  expect_ok(train("diffusion --part upper --run " + b + " --resume --nproc 2"));
  EXPECT_LT(weights_difference(one + weights, b + weights), 5e-3);
}

TEST_F(TrainDistributed, AKilledRankStopsTheOtherNamingIt) {
  const int port = sage::dist::free_port();
  const std::string run = dir.file("run");
  const std::string command =
      train("vqvae --part upper --run " + run + " --set vqvae.epochs=500 --dist-timeout 20");
  auto start = [&](int rank) {
    const pid_t pid = fork();
    if (pid == 0) {
      const std::string line = "exec " + with_world(rank, 2, port) + command + " > " +
                               dir.file("rank" + std::to_string(rank)) + " 2>&1";
      execl("/bin/sh", "sh", "-c", line.c_str(), static_cast<char*>(nullptr));
      _exit(127);
    }
    return pid;
  };
  const pid_t rank0 = start(0), rank1 = start(1);
  // Mid-run: once rank 0 checkpointed an epoch.
  const std::string checkpoint = run + "/vqvae-upper/checkpoint.pt";
  for (int i = 0; i < 600 && !fs::exists(checkpoint); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  ASSERT_TRUE(fs::exists(checkpoint)) << sage::test::read_bytes(dir.file("rank0"));
  kill(rank1, SIGKILL);
  const auto killed = std::chrono::steady_clock::now();
  int status = 0, rank1_status = 0;
  waitpid(rank1, &rank1_status, 0);
  pid_t done = 0;
  while ((done = waitpid(rank0, &status, WNOHANG)) == 0 &&
         std::chrono::steady_clock::now() - killed < std::chrono::seconds(40))
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  if (done == 0) {
    kill(rank0, SIGKILL);
    waitpid(rank0, &status, 0);
    FAIL() << "rank 0 still ran 40 s after rank 1 was killed";
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  EXPECT_LT(seconds, 20.0);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_NE(WEXITSTATUS(status), 0);
  const std::string out = sage::test::read_bytes(dir.file("rank0"));
  EXPECT_NE(out.find("sage: error: rank 1: stopped answering"), std::string::npos) << out;
  // Nothing half-written: no temporary left, and the checkpoint reads back whole.
  for (const auto& entry : fs::directory_iterator(run + "/vqvae-upper"))
    EXPECT_EQ(entry.path().filename().string().find(".tmp"), std::string::npos) << entry.path();
  EXPECT_EQ(sage::train::read_checkpoint_info(checkpoint).at("stage"), "vqvae-upper");
}

TEST_F(TrainDistributed, BadSettingsFailBeforeTraining) {
  const std::string run = dir.file("run");
  const std::string command = train("vqvae --part upper --run " + run);
  auto expect_error = [&](const std::string& line, const std::string& message) {
    const auto r = run_command(line);
    EXPECT_EQ(r.exit_code, 1) << line << "\n" << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << line << "\n" << r.out;
  };
  expect_error("env WORLD_SIZE=0 RANK=0 MASTER_PORT=1234 " + command,
               "sage: error: WORLD_SIZE: 0 is out of range: expected at least 1");
  expect_error("env WORLD_SIZE=2 RANK=2 MASTER_PORT=1234 " + command,
               "sage: error: RANK: 2 is out of range: expected 0 to WORLD_SIZE-1 = 1");
  expect_error("env WORLD_SIZE=2 RANK=one MASTER_PORT=1234 " + command,
               "sage: error: RANK: 'one' is not a whole number");
  expect_error("env WORLD_SIZE=2 RANK=0 " + command, "sage: error: MASTER_PORT: is not set");
  expect_error("env WORLD_SIZE=2 " + command + " --nproc 2", "sage: error: --nproc: WORLD_SIZE is set");
  // A port something listens on already.
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_ANY);
  socklen_t length = sizeof addr;
  ASSERT_EQ(bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  ASSERT_EQ(listen(fd, 1), 0);
  ASSERT_EQ(getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &length), 0);
  expect_error(
      with_world(0, 2, ntohs(addr.sin_port)) + command + " --dist-timeout 5",
      "sage: error: MASTER_PORT: rank 0 cannot listen on 127.0.0.1:" + std::to_string(ntohs(addr.sin_port)));
  close(fd);
  // Ranks of different configurations: each names the field.
  const int port = sage::dist::free_port();
  const auto r =
      run_command("{ (" + with_world(1, 2, port) + command + " --set vqvae.lr=1e-3 --dist-timeout 20 > " +
                  dir.file("rank1") + " 2>&1; echo $? > " + dir.file("rank1.code") + ") & " +
                  with_world(0, 2, port) + command + " --dist-timeout 20; wait; }");
  EXPECT_NE(r.out.find("sage: error: configuration: rank 1's train.vqvae.lr differs from rank 0's"),
            std::string::npos)
      << r.out;
  EXPECT_NE(sage::test::read_bytes(dir.file("rank1")).find("configuration: rank 1's train.vqvae.lr differs"),
            std::string::npos)
      << sage::test::read_bytes(dir.file("rank1"));
  EXPECT_EQ(sage::test::read_bytes(dir.file("rank1.code")), "1\n");
  EXPECT_FALSE(fs::exists(run + "/vqvae-upper/checkpoint.pt"));
  // A batch the ranks cannot share.
  expect_error(train("vqvae --part upper --run " + dir.file("small") + " --set vqvae.batch_size=2 --nproc 3"),
               "sage: error: train.vqvae.batch_size: 2 crops per step cannot be shared by 3 ranks");
}

}  // namespace
