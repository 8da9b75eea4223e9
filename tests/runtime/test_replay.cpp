// examples/replay.c (build/sage_replay), the example integrators copy, as a command: it never
// writes over its inputs, never leaves a half-written output or exits 0 without a whole one,
// reads a row of any length as one push, and says what it skipped, ignored or restarted.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "test_util.h"

namespace {

namespace fs = std::filesystem;
using sage::test::TempDir;

const std::string kModel = std::string(SAGE_SOURCE_DIR) + "/models/sage-small.sage";
const std::string kReplay = (fs::path(SAGE_BINARY).parent_path() / "sage_replay").string();

// A path as one shell word (the test paths hold no quote).
std::string shell_word(const std::string& s) { return "'" + s + "'"; }

sage::test::CommandResult replay(const std::string& recording, const std::string& out,
                                 const std::string& shell_prefix = "") {
  return sage::test::run_command(shell_prefix + "OMP_NUM_THREADS=2 " + shell_word(kReplay) + " " +
                                 shell_word(kModel) + " " + shell_word(recording) + " " + shell_word(out));
}

// One recording row of someone standing still, at `time`, its fields joined by `separator`.
std::string row(double time, const std::string& separator = ",") {
  const char* fields[] = {"0", "0", "1.62", "0",    "0",    "0",   "1", "0.2", "0.25", "1.1", "0",
                          "0", "0", "1",    "-0.2", "0.25", "1.1", "0", "0",   "0",    "1"};
  char timestamp[32];
  std::snprintf(timestamp, sizeof timestamp, "%.17g", time);
  std::string line = timestamp;
  for (const char* field : fields) line += separator + field;
  return line + "\n";
}

// A header and `rows` rows at 60 fps.
std::string recording(int rows) {
  std::string text =
      "timestamp,head_px,head_py,head_pz,head_qx,head_qy,head_qz,head_qw,left_px,left_py,"
      "left_pz,left_qx,left_qy,left_qz,left_qw,right_px,right_py,right_pz,right_qx,right_qy,"
      "right_qz,right_qw\n";
  for (int i = 0; i < rows; ++i) text += row(i / 60.0);
  return text;
}

size_t count_lines(const std::string& text) { return size_t(std::count(text.begin(), text.end(), '\n')); }

TEST(Replay, NeverWritesOverItsInputs) {
  TempDir dir;
  const std::string rec = dir.file("rec.csv"), link = dir.file("link.csv"),
                    model_link = dir.file("model.bvh");
  sage::test::write_bytes(rec, recording(4));
  fs::create_symlink(rec, link);
  fs::create_hard_link(kModel, model_link);
  const std::string model_before = sage::test::read_bytes(kModel);
  for (const std::string& out : {rec, link}) {
    auto run = replay(rec, out);
    EXPECT_EQ(run.exit_code, 2) << run.out;
    EXPECT_CONTAINS(run.out, out + ": is an input (" + rec + "); choose another output path");
  }
  for (const std::string& out : {kModel, model_link}) {
    auto run = replay(rec, out);
    EXPECT_EQ(run.exit_code, 2) << run.out;
    EXPECT_CONTAINS(run.out, out + ": is an input (" + kModel + ")");
  }
  EXPECT_EQ(sage::test::read_bytes(rec), recording(4));
  EXPECT_TRUE(fs::is_symlink(link));
  EXPECT_TRUE(sage::test::read_bytes(kModel) == model_before);
}

// An output that is a link to a file: the file is replaced, the link stays; the temporary is
// made beside the file, never followed through a link planted at its name.
TEST(Replay, ALinkedOutputIsWrittenThroughAndStaysALink) {
  TempDir dir;
  const std::string rec = dir.file("rec.csv"), link = dir.file("link.csv");
  fs::create_directories(dir.file("takes"));
  const std::string target = dir.file("takes/out.csv");
  sage::test::write_bytes(rec, recording(4));
  sage::test::write_bytes(target, "previous\n");
  fs::create_symlink(target, link);
  auto run = replay(rec, link);
  ASSERT_EQ(run.exit_code, 0) << run.out;
  EXPECT_TRUE(fs::is_symlink(link));
  EXPECT_EQ(count_lines(sage::test::read_bytes(target)), 1u + 4u);
  int files = 0;
  for ([[maybe_unused]] const auto& entry : fs::directory_iterator(dir.file("takes"))) ++files;
  EXPECT_EQ(files, 1);
  // --help is no error; a wrong count of arguments is.
  auto help = sage::test::run_command(shell_word(kReplay) + " --help");
  EXPECT_EQ(help.exit_code, 0) << help.out;
  EXPECT_CONTAINS(help.out, "usage: ");
  EXPECT_EQ(sage::test::run_command(shell_word(kReplay) + " a b").exit_code, 2);
}

TEST(Replay, AFullDiskFailsAndLeavesNoHalfFile) {
  TempDir dir;
  const std::string rec = dir.file("rec.csv"), out = dir.file("out.bvh");
  sage::test::write_bytes(rec, recording(30));
  // A special file is written directly, and its write error is the exit status.
  auto full = replay(rec, "/dev/full");
  EXPECT_EQ(full.exit_code, 1) << full.out;
  EXPECT_CONTAINS(full.out, "/dev/full: cannot write: No space left on device");
  // A disk that fills up halfway (a 4 KiB file size limit): the previous output stays whole
  // and no temporary is left.
  sage::test::write_bytes(out, "previous\n");
  auto limited = replay(rec, out, "trap '' XFSZ; ulimit -f 4; ");
  EXPECT_EQ(limited.exit_code, 1) << limited.out;
  EXPECT_CONTAINS(limited.out, out + ": cannot write: File too large");
  EXPECT_EQ(sage::test::read_bytes(out), "previous\n");
  int files = 0;
  for ([[maybe_unused]] const auto& entry : fs::directory_iterator(dir.path())) ++files;
  EXPECT_EQ(files, 2);  // rec.csv, out.bvh
  // Without the limit it is replaced.
  auto run = replay(rec, out);
  ASSERT_EQ(run.exit_code, 0) << run.out;
  EXPECT_EQ(sage::test::read_bytes(out).rfind("HIERARCHY\n", 0), 0u);
}

TEST(Replay, NoBodiesIsAFailureAndWritesNothing) {
  TempDir dir;
  const std::string rec = dir.file("rec.csv"), out = dir.file("out.bvh");
  sage::test::write_bytes(rec, recording(0) + "# nothing recorded\n1,2,3\n");
  auto run = replay(rec, out);
  EXPECT_EQ(run.exit_code, 1) << run.out;
  EXPECT_CONTAINS(run.out, rec + ":3: expected 22 numbers, found 3; row skipped");
  EXPECT_CONTAINS(run.out, rec + ": no body frames (0 pushes, 1 rows skipped): " + out + " not written");
  EXPECT_FALSE(fs::exists(out));
}

// Rows padded past fgets' usual 4 KiB buffer are still one push each: the bodies are those of
// the same rows unpadded.
TEST(Replay, ALongRowIsOneRow) {
  TempDir dir;
  const std::string plain = dir.file("plain.csv"), padded = dir.file("padded.csv");
  std::string text = recording(0);
  for (int i = 0; i < 24; ++i) text += row(i / 60.0, "," + std::string(250, ' '));
  ASSERT_GT(text.find('\n', text.find('\n') + 1) - text.find('\n'), 5000u);
  sage::test::write_bytes(plain, recording(24));
  sage::test::write_bytes(padded, text);
  auto a = replay(plain, dir.file("plain_out.csv")), b = replay(padded, dir.file("padded_out.csv"));
  ASSERT_EQ(a.exit_code, 0) << a.out;
  ASSERT_EQ(b.exit_code, 0) << b.out;
  EXPECT_CONTAINS(b.out, "24 pushes, 24 body frames");
  EXPECT_EQ(sage::test::read_bytes(dir.file("padded_out.csv")),
            sage::test::read_bytes(dir.file("plain_out.csv")));
}

// A gap restarts the motion: the restarted push's body is kept and the restart reported with
// its line; a stale timestamp is reported too.
TEST(Replay, RestartsAndIgnoredPushesAreReportedAndRestartedBodiesKept) {
  TempDir dir;
  const std::string rec = dir.file("rec.csv"), out = dir.file("out.csv");
  std::string text = recording(20);                          // lines 2-21
  for (int i = 0; i < 10; ++i) text += row(2.0 + i / 60.0);  // line 22 restarts
  text += row(2.0);                                          // line 32: stale
  sage::test::write_bytes(rec, text);
  auto run = replay(rec, out);
  ASSERT_EQ(run.exit_code, 0) << run.out;
  EXPECT_CONTAINS(run.out,
                  rec +
                      ":22: 1.683 s after the previous push, longer than max_gap_seconds (0.5 s): the "
                      "motion history restarted here");
  EXPECT_CONTAINS(run.out,
                  rec + ":32: timestamp 2 is not after the previous push's (2.1499999999999999); ignored");
  EXPECT_CONTAINS(run.out, "31 pushes, 30 body frames");
  EXPECT_CONTAINS(run.out,
                  "0 rows skipped, 1 pushes ignored (out of order), 1 restarts after a tracking gap");
  EXPECT_EQ(count_lines(sage::test::read_bytes(out)), 1u + 30u);  // header and every body
}

}  // namespace
