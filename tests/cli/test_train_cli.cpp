// `sage train` as a user runs it: a stage from the command line with --set overrides, clear
// errors for bad settings, and Ctrl-C saving a checkpoint that --resume continues.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <thread>

#include "../train/train_fixtures.h"
#include "test_util.h"

namespace {

namespace fs = std::filesystem;
using sage::test::run_command;
using sage::test::TempDir;

struct TrainCli : ::testing::Test {
  TempDir dir;
  std::string data = dir.file("data"), preset;
  void SetUp() override {
    sage::test::write_training_data(data);
    preset = sage::test::write_tiny_preset(dir.path());
  }
  std::string train(const std::string& args) const {
    return std::string(SAGE_BINARY) + " -q train " + args + " --data " + data + " --config " + preset;
  }
};

TEST_F(TrainCli, TrainsAStageWithOverrides) {
  auto r = run_command(train("vqvae --part lower --run " + dir.file("run") +
                             " --set vqvae.epochs=1 --set vqvae.windows_per_sequence=8 --seed 3"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_TRUE(fs::is_regular_file(dir.file("run/vqvae-lower/weights.sage")));
  const std::string config = sage::test::read_bytes(dir.file("run/config.json"));
  EXPECT_NE(config.find("\"windows_per_sequence\": 8"), std::string::npos);
  EXPECT_NE(config.find("\"seed\": 3"), std::string::npos);
}

TEST_F(TrainCli, BadSettingsFailWithOneLine) {
  auto r = run_command(train("decoder --run " + dir.file("run") + " --set decoder.epoch=3"));
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find("sage: error: --set decoder.epoch=3: no training setting 'decoder.epoch'"),
            std::string::npos)
      << r.out;
  r = run_command(train("refiner --run " + dir.file("run2")));
  EXPECT_EQ(r.exit_code, 1);
  // what to train first: the earliest stage the refiner needs
  EXPECT_NE(r.out.find("sage train vqvae --part upper"), std::string::npos) << r.out;
}

TEST_F(TrainCli, CtrlCSavesACheckpointAndResumeFinishes) {
  const std::string run = dir.file("run");
  const std::string command = train("vqvae --part upper --run " + run + " --set vqvae.epochs=200") + " > " +
                              dir.file("out.txt") + " 2>&1";
  pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    execl("/bin/sh", "sh", "-c", ("exec " + command).c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  // Interrupt once the first epoch's checkpoint exists.
  const std::string checkpoint = run + "/vqvae-upper/checkpoint.pt";
  for (int i = 0; i < 1200 && !fs::exists(checkpoint); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  ASSERT_TRUE(fs::exists(checkpoint)) << sage::test::read_bytes(dir.file("out.txt"));
  kill(pid, SIGINT);
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 130) << sage::test::read_bytes(dir.file("out.txt"));
  EXPECT_NE(sage::test::read_bytes(dir.file("out.txt")).find("--resume"), std::string::npos);
  EXPECT_FALSE(fs::exists(run + "/vqvae-upper/weights.sage"));

  // Without --resume the checkpoint is kept; with it the stage finishes (fewer epochs now).
  auto again = run_command(train("vqvae --part upper --run " + run));
  EXPECT_EQ(again.exit_code, 1);
  auto resumed = run_command(train("vqvae --part upper --run " + run + " --resume --set vqvae.epochs=2"));
  ASSERT_EQ(resumed.exit_code, 0) << resumed.out;
  EXPECT_TRUE(fs::is_regular_file(run + "/vqvae-upper/weights.sage"));
}

}  // namespace
