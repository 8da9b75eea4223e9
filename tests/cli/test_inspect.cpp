// `sage inspect`: summaries of generated npz, npy and BVH files, and one-line errors.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <torch/torch.h>

#include "io/npy.h"
#include "format/zip.h"
#include "hostile_npz.h"
#include "test_util.h"

using sage::test::run_command;
using sage::test::TempDir;

namespace {

std::string inspect(const std::string& path) { return std::string(SAGE_BINARY) + " inspect '" + path + "'"; }

TEST(Inspect, Npz) {
  TempDir dir;
  std::string path = dir.file("motion.npz");
  at::Tensor poses = torch::arange(12, torch::kDouble).reshape({4, 3});  // 0..11
  at::Tensor with_nan = torch::tensor({1.0, std::nan(""), 3.0}, torch::kDouble);
  sage::test::write_unchecked_npz(path,
                                  {{"poses", poses},
                                   {"rate", torch::tensor(30.0, torch::kDouble)},
                                   {"mask", torch::tensor({true, false, true})},
                                   {"gaps", with_nan},
                                   {"none", torch::zeros({0, 3})}},
                                  {{"gender", "female"}});
  auto r = run_command(inspect(path));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_CONTAINS(r.out, "motion.npz: npz archive, 6 arrays");
  EXPECT_CONTAINS(r.out, "poses   <f8  (4, 3)  min 0  max 11  mean 5.5\n");
  EXPECT_CONTAINS(r.out, "rate    <f8  ()      30\n");
  EXPECT_CONTAINS(r.out, "gender  <U6  ()      'female'\n");
  EXPECT_CONTAINS(r.out, "mask    |b1  (3,)    2 of 3 true\n");
  EXPECT_CONTAINS(r.out, "gaps    <f8  (3,)    min 1  max 3  mean 2  (1 NaN/inf, left out)\n");
  EXPECT_CONTAINS(r.out, "none    <f4  (0, 3)  empty\n");

  std::string npy = dir.file("one.npy");
  sage::io::write_npy(npy, torch::tensor({-2, 4}, torch::kInt));
  r = run_command(inspect(npy));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_CONTAINS(r.out, "one.npy: npy array");
  EXPECT_CONTAINS(r.out, "(array)  <i4  (2,)  min -2  max 4  mean 1\n");
}

// Statistics come in chunks (bounded memory) and must equal those of the whole array; a small
// archive claiming a huge array fails at once with the limit named.
TEST(Inspect, LargeArraysInChunksAndBombsRefused) {
  TempDir dir;
  std::string path = dir.file("large.npy");
  sage::io::write_npy(path, torch::arange(3000001, torch::kFloat));  // three chunks and one value
  auto r = run_command(inspect(path));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_CONTAINS(r.out, "(array)  <f4  (3000001,)  min 0  max 3e+06  mean 1.5e+06\n");

  sage::format::ZipWriter zip;
  zip.add("big.npy", std::string(4096, '\0'), true);
  std::string bytes = zip.finish();
  const size_t central = bytes.find("PK\x01\x02");
  const uint32_t claimed = 2160000000u;  // 2.16 GB in a 4 KB archive
  std::memcpy(&bytes[central + 24], &claimed, 4);
  const std::string bomb = dir.file("bomb.npz");
  sage::test::write_bytes(bomb, bytes);
  r = run_command(inspect(bomb));
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_CONTAINS(r.out, "bomb.npz[big.npy]: entry of 2160000000 bytes is larger than 512 MiB");
}

TEST(Inspect, Bvh) {
  TempDir dir;
  std::string path = dir.file("walk.bvh");
  sage::test::write_bytes(
      path,
      "HIERARCHY\n"
      "ROOT Hips\n{\n  OFFSET 0 0 0\n"
      "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      "  JOINT Spine\n  {\n    OFFSET 0 10 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
      "    End Site\n    {\n      OFFSET 0 5 0\n    }\n  }\n}\n"
      "MOTION\nFrames: 3\nFrame Time: 0.04\n"
      "0 90 0 0 0 0 0 0 0\n1 90 0 0 0 0 10 0 0\n2 90 0 0 0 0 20 0 0\n");
  auto r = run_command(inspect(path));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_CONTAINS(r.out, "walk.bvh: BVH motion\n");
  EXPECT_CONTAINS(r.out, "joints    2: Hips, Spine\n");
  EXPECT_CONTAINS(r.out, "channels  9\n");
  EXPECT_CONTAINS(r.out, "frames    3\n");
  EXPECT_CONTAINS(r.out, "fps       25 (frame time 0.04 s)\n");
  EXPECT_CONTAINS(r.out, "duration  0.12 s\n");
}

TEST(Inspect, DirectoryMissingAndUnknownFilesFailWithOneLine) {
  TempDir dir;
  sage::test::write_bytes(dir.file("notes.txt"), "just text\n");
  for (const auto& [path, message] : std::vector<std::pair<std::string, std::string>>{
           {dir.path(), "is a directory"},
           {dir.file("missing.npz"), "no such file"},
           {dir.file("notes.txt"), "unrecognised file format (expected one of: "}}) {
    auto r = run_command(inspect(path));
    EXPECT_EQ(r.exit_code, 1) << r.out;
    EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1) << r.out;
    EXPECT_CONTAINS(r.out, "sage: error: " + path);
    EXPECT_CONTAINS(r.out, message);
  }
}

}  // namespace
