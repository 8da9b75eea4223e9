// Data-parallel `sage train` on localhost over Gloo: 2 ranks train every stage to the weights 1
// rank gives on the same global batches (to float32 rounding, random terms included), with the
// same loss and validation figures; a checkpoint moves between world sizes, a killed rank stops
// the other naming it, and bad settings fail before training. Each process runs one thread
// (-j 1), so that the runs stay quick beside other work.
#include <gtest/gtest.h>
#include <torch/torch.h>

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
#include "test_util.h"
#include "train/checkpoint.h"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using sage::test::run_command;
using sage::test::TempDir;

// The tiny preset in float32 (bf16 products would round each rank's half of a gradient apart
// from the whole batch's), with every random term on (dropout, joint masks, diffusion noise,
// timesteps and condition masks, step noise in sampling, the refiner's input noise): one epoch
// of 4 steps per stage (2 for the upper diffusion model, to resume within; 2 for the decoder:
// sampled latents, then joint fine-tuning), so that how a batch is split can change only the
// rounding.
json equivalence_preset() {
  json p = sage::test::tiny_preset();
  p["model"]["diffusion"].update({{"condition_mask_rows", 2}, {"eta", 0.5}});
  p["train"]["precision"] = "fp32";
  p["train"]["vqvae"]["epochs"] = 1;
  p["train"]["diffusion_upper"]["epochs"] = 2;
  p["train"]["diffusion_lower"]["epochs"] = 1;
  p["train"]["decoder"].update({{"epochs", 2}, {"decoder_only_epochs", 1}, {"encoded_latent_epochs", 0}});
  p["train"]["refiner"].update(
      {{"epochs", 1}, {"crops_per_sequence", 2}, {"input_noise", 0.01}, {"milestones", json::array()}});
  p["train"]["validation"].update({{"windows", 24}, {"sequences", 2}});
  return p;
}

const std::vector<std::string> kStages = {"vqvae-upper",     "vqvae-lower", "diffusion-upper",
                                          "diffusion-lower", "decoder",     "refiner"};

// The tensors of a stage's checkpoint (its last epoch's weights) by name.
std::vector<std::pair<std::string, torch::Tensor>> checkpoint_tensors(const std::string& path) {
  torch::serialize::InputArchive archive;
  archive.load_from(path);
  c10::IValue info;
  archive.read("info", info);
  std::vector<std::pair<std::string, torch::Tensor>> out;
  const json names = json::parse(info.toStringRef())["tensors"];
  for (size_t i = 0; i < names.size(); ++i) {
    torch::Tensor t;
    archive.read("tensor_" + std::to_string(i), t, /*is_buffer=*/true);
    out.emplace_back(names[i].get<std::string>(), t.to(torch::kDouble));
  }
  return out;
}

// The coordinates of a tensor whose gradient is zero in exact arithmetic: the attention's key
// biases (softmax ignores what a query adds to all its logits alike). Their float32 gradient is
// rounding noise, which Adam normalises to steps of up to the learning rate, so that two runs
// move them apart by the rounding of their sums: they are compared apart. Empty: none.
torch::Tensor key_bias(const std::string& name, const torch::Tensor& t) {
  auto ends_with = [&](const std::string& tail) {
    return name.size() >= tail.size() && name.compare(name.size() - tail.size(), tail.size(), tail) == 0;
  };
  if (ends_with("attn.key.bias")) return t;
  if (ends_with("attn.qkv.bias")) return t.narrow(0, t.size(0) / 3, t.size(0) / 3);  // query, key, value
  return {};
}

// The other coordinates of `t`.
torch::Tensor without_key_bias(const std::string& name, const torch::Tensor& t) {
  if (!key_bias(name, t).defined()) return t;
  if (t.size(0) % 3 == 0 && name.find("qkv") != std::string::npos)
    return torch::cat({t.narrow(0, 0, t.size(0) / 3), t.narrow(0, 2 * t.size(0) / 3, t.size(0) / 3)});
  return torch::Tensor();
}

// How far two runs' weights are apart: per tensor the largest difference of a coordinate over
// the tensor's largest magnitude, the largest over the tensors (and which), the key biases
// apart; the largest difference of a key bias's coordinate; the norm of all differences over
// the norm of all weights.
struct Difference {
  double largest = 0, key_bias = 0, norm = 0;
  std::string tensor;
};

Difference weights_difference(const std::string& a, const std::string& b) {
  const auto ta = checkpoint_tensors(a), tb = checkpoint_tensors(b);
  EXPECT_EQ(ta.size(), tb.size());
  Difference out;
  double differences = 0, norms = 0;
  for (size_t i = 0; i < ta.size() && i < tb.size(); ++i) {
    EXPECT_EQ(ta[i].first, tb[i].first);
    const auto& x = ta[i].second;
    const auto& y = tb[i].second;
    const std::string& name = ta[i].first;
    differences += (x - y).pow(2).sum().item<double>();
    norms += x.pow(2).sum().item<double>();
    if (const auto k = key_bias(name, x); k.defined())
      out.key_bias = std::max(out.key_bias, (k - key_bias(name, y)).abs().max().item<double>());
    const auto xs = without_key_bias(name, x), ys = without_key_bias(name, y);
    if (!xs.defined() || xs.numel() == 0) continue;
    const double scale = xs.abs().max().item<double>();
    if (scale == 0) continue;
    const double d = (xs - ys).abs().max().item<double>() / scale;
    if (d > out.largest) {
      out.largest = d;
      out.tensor = name;
    }
  }
  out.norm = std::sqrt(differences / std::max(1e-30, norms));
  return out;
}

// The epochs' records in RUN/<stage>/log.jsonl.
std::vector<json> epoch_records(const std::string& log) {
  std::vector<json> out;
  std::istringstream lines(sage::test::read_bytes(log));
  for (std::string line; std::getline(lines, line);) out.push_back(json::parse(line));
  return out;
}

struct TrainDistributed : ::testing::Test {
  TempDir dir;
  std::string data = dir.file("data"), preset = dir.file("equivalence.json");
  void SetUp() override {
    sage::test::write_training_data(data);
    std::ofstream(preset) << equivalence_preset().dump(1);
  }
  std::string train(const std::string& args) const {
    return std::string(SAGE_BINARY) + " -q -j 1 train " + args + " --data " + data + " --config " + preset;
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

// `train all` on 2 ranks against 1 rank: every stage's weights after its last step agree to the
// rounding of float32 sums (measured: the largest difference at most 1.2e-4 of a tensor's
// largest magnitude, in the refiner's zero-started residual layer, elsewhere below 2e-5; the
// norm of all differences below 1.2e-6 of the weights'), and so do the loss and validation
// figures in the logs (below 3.2e-5), which rank 0 writes alone from the figures every rank
// reduced.
TEST_F(TrainDistributed, TwoRanksTrainEveryStageAsOneRankOnTheWholeBatch) {
  const std::string one = dir.file("one"), two = dir.file("two");
  expect_ok(train("all --run " + one));
  expect_ok(train("all --run " + two + " --nproc 2"));
  for (const std::string& stage : kStages) {
    const Difference d =
        weights_difference(one + "/" + stage + "/checkpoint.pt", two + "/" + stage + "/checkpoint.pt");
    std::printf(
        "%s: largest difference %.3g of %s's largest magnitude; key biases %.3g; norm of the differences "
        "%.3g\n",
        stage.c_str(), d.largest, d.tensor.c_str(), d.key_bias, d.norm);
    EXPECT_LT(d.largest, 1e-3) << stage << ": " << d.tensor;
    EXPECT_LT(d.key_bias, 1e-4) << stage;
    EXPECT_LT(d.norm, 1e-5) << stage;
    // One writer: rank 0's log holds each epoch once, with the figures of the whole batches and
    // of all the validation data.
    const auto records = epoch_records(one + "/" + stage + "/log.jsonl");
    const auto two_records = epoch_records(two + "/" + stage + "/log.jsonl");
    ASSERT_EQ(two_records.size(), records.size()) << stage;
    size_t figures = 0;
    for (size_t i = 0; i < records.size(); ++i)
      for (const auto& item : records[i].items()) {
        if (item.key() == "seconds" || !item.value().is_number_float()) continue;
        ASSERT_TRUE(two_records[i].contains(item.key())) << stage << " " << item.key();
        const double x = item.value().get<double>();
        EXPECT_NEAR(two_records[i][item.key()].get<double>(), x, 1e-4 * std::abs(x) + 1e-5)
            << stage << " epoch " << i << " " << item.key();
        figures += item.key().rfind("val_", 0) == 0;
      }
    EXPECT_GT(figures, 0u) << stage;  // validation figures too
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
  EXPECT_LT(weights_difference(one + "/diffusion-upper/checkpoint.pt", a + "/diffusion-upper/checkpoint.pt")
                .largest,
            1e-4);
  const std::string b = copy_run(one, "one_then_two", {"vqvae-upper"});
  expect_ok(train("diffusion --part upper --run " + b + " --stop-after-steps 5"), 130);
  ASSERT_FALSE(fs::exists(b + weights));
  expect_ok(train("diffusion --part upper --run " + b + " --resume --nproc 2"));
  EXPECT_LT(weights_difference(one + "/diffusion-upper/checkpoint.pt", b + "/diffusion-upper/checkpoint.pt")
                .largest,
            1e-4);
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
  expect_error(train("vqvae --part upper --run " + dir.file("small") + " --set vqvae.batch_size=1 --nproc 2"),
               "sage: error: train.vqvae.batch_size: 1 crops per step cannot be shared by 2 ranks");
}

}  // namespace
