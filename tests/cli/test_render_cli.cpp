// `sage render` and `sage view` end to end on a small synthetic prepared sequence.
#include <gtest/gtest.h>

#include <filesystem>

#include "../render/render_fixtures.h"
#include "data/sequence.h"
#include "io/npy.h"
#include "test_util.h"

namespace {

class RenderCli : public ::testing::Test {
 protected:
  void SetUp() override {
    auto sequence = sage::test::walking_sequence(40);
    seq_ = dir_.file("walk.npz");
    pred_ = dir_.file("walk_pred.npy");
    sage::data::write_sequence(seq_, sequence);
    sage::io::write_npy(pred_, sequence.rotation_local);
  }
  sage::test::CommandResult sage(const std::string& args) {
    return sage::test::run_command(std::string(SAGE_BINARY) + " -q " + args);
  }
  std::string head(const std::string& path, size_t n) { return sage::test::read_bytes(path).substr(0, n); }
  sage::test::TempDir dir_;
  std::string seq_, pred_;
};

}  // namespace

TEST_F(RenderCli, StillsAndAnimationsOfSequencesAndPredictions) {
  auto png = dir_.file("gt.png");
  auto r = sage("render " + seq_ + " -o " + png + " --size 320x200 --frame 5");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_EQ(head(png, 4), "\x89PNG");

  auto gif = dir_.file("cmp.gif");
  r = sage("render " + seq_ + " --pred " + pred_ + " -o " + gif +
           " --size 320x180 --frames 0:20 --stride 5 --layout overlay");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_EQ(head(gif, 6), "GIF89a");

  auto swapped = dir_.file("swapped.png");
  r = sage("render " + pred_ + " --gt " + seq_ + " -o " + swapped + " --size 320x180");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_TRUE(std::filesystem::exists(swapped));
}

TEST_F(RenderCli, BadInputsGiveOneLineErrors) {
  auto r = sage("render " + pred_ + " -o " + dir_.file("x.png"));
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find("needs its sequence"), std::string::npos) << r.out;
  r = sage("render " + seq_ + " -o " + dir_.file("x.png") + " --size big");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find("WIDTHxHEIGHT"), std::string::npos) << r.out;
  r = sage("render " + seq_ + " -o " + dir_.file("x.gif") + " --frames 30:90");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find(seq_ + ": frame range 30:90 (--frames) is not within the motion's 40 frames"),
            std::string::npos)
      << r.out;
  EXPECT_FALSE(std::filesystem::exists(dir_.file("x.gif")));
  r = sage("render " + seq_ + " -o " + dir_.file("x.png") + " --size 8x8");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find("--size: image size 8x8 outside 16..8192"), std::string::npos) << r.out;
  // The page is HTML whatever the name says: another extension is refused, nothing written.
  r = sage("view " + seq_ + " -o " + dir_.file("page.png"));
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find(dir_.file("page.png") + ": unsupported output format '.png' (expected .html"),
            std::string::npos)
      << r.out;
  EXPECT_FALSE(std::filesystem::exists(dir_.file("page.png")));
}

TEST_F(RenderCli, ViewWritesOneSelfContainedPage) {
  auto html = dir_.file("page.html");
  auto r = sage("view " + seq_ + " " + pred_ + " -o " + html);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  std::string page = sage::test::read_bytes(html);
  EXPECT_NE(page.find("WebGLRenderer"), std::string::npos);
  EXPECT_NE(page.find("\"label\":\"prediction\""), std::string::npos);
  EXPECT_EQ(page.find("@SAGE_"), std::string::npos);
}
