// The C# binding (bindings/unity) against the C example: ReplayCheck.exe (Mono) and sage_replay
// replay the same recording through libsage.so and must write the same bodies. ReplayCheck's
// exit status also covers its own checks: no managed allocation per frame, the structs' layout
// and the error paths.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "test_util.h"

namespace {

using sage::test::TempDir;

// replay.c's body CSV: the header, then per row frame_index, timestamp and 161 floats.
struct BodyTable {
  std::string header;
  std::vector<std::vector<double>> rows;
};

// Each value is read as the type it was written from (%.9g or G9 of a float), so that the two
// writers' different rounding of exact ties (0.6025390625: "0.602539062" and "0.602539063")
// reads back as the same float.
BodyTable read_body_csv(const std::string& path) {
  BodyTable table;
  std::ifstream in(path);
  std::getline(in, table.header);
  std::string line;
  while (std::getline(in, line)) {
    std::vector<double> row;
    std::stringstream fields(line);
    std::string field;
    while (std::getline(fields, field, ',')) {
      if (row.size() == 0)
        row.push_back(double(std::strtoll(field.c_str(), nullptr, 10)));
      else if (row.size() == 1)
        row.push_back(std::strtod(field.c_str(), nullptr));
      else
        row.push_back(std::strtof(field.c_str(), nullptr));
    }
    table.rows.push_back(std::move(row));
  }
  return table;
}

std::string quoted(const std::string& text) { return "'" + text + "'"; }

#ifdef SAGE_CSHARP_REPLAY
const char* const kReplayCheck = SAGE_CSHARP_REPLAY;
#else
const char* const kReplayCheck = nullptr;  // bindings/unity/CMakeLists.txt found no mcs or mono
#endif

// Empty when the C# check can run, else why not.
std::string why_no_csharp() {
  if (!kReplayCheck) return "built without the C# binding's ReplayCheck.exe (no mcs or mono)";
  if (sage::test::run_command("command -v mono").exit_code != 0) return "mono is not on PATH";
  return "";
}

const std::filesystem::path kBuildDir = std::filesystem::path(SAGE_BINARY).parent_path();

// Both programs on one thread each (the products' sums then round alike, and a busy CI machine
// does not stall a multi-threaded team at every barrier) and the build folder's libsage.so.
std::string environment() { return "OMP_NUM_THREADS=1 LD_LIBRARY_PATH=" + quoted(kBuildDir.string()) + " "; }

std::string replay_check(const std::string& arguments) {
  return environment() + "mono " + quoted(kReplayCheck) + " " + arguments;
}

TEST(CSharpBinding, GivesTheReplayExamplesBodies) {
  const std::string skip = why_no_csharp();
  if (!skip.empty()) GTEST_SKIP() << skip;
  const std::string source = SAGE_SOURCE_DIR;
  const std::string model = source + "/models/sage-small.sage";
  ASSERT_TRUE(std::filesystem::exists(model)) << model;
  TempDir dir;
  // The example recording's two header lines and first 150 frames: quick to replay twice.
  const std::string recording = dir.file("recording.csv");
  {
    std::ifstream in(source + "/examples/walk-elderly.csv");
    std::ofstream out(recording);
    std::string line;
    for (int i = 0; i < 152 && std::getline(in, line); ++i) out << line << "\n";
    ASSERT_TRUE(out.good()) << recording;
  }
  const std::string from_c = dir.file("replay_c.csv"), from_csharp = dir.file("replay_csharp.csv");
  const std::string arguments = quoted(model) + " " + quoted(recording) + " ";

  const std::string c_replay = quoted((kBuildDir / "sage_replay").string());
  auto c_run = sage::test::run_command(environment() + c_replay + " " + arguments + quoted(from_c));
  ASSERT_EQ(c_run.exit_code, 0) << c_run.out;
  auto csharp_run = sage::test::run_command(replay_check(arguments + quoted(from_csharp)));
  ASSERT_EQ(csharp_run.exit_code, 0) << csharp_run.out;  // its allocation and error-path checks
  EXPECT_CONTAINS(csharp_run.out, "and their body reads: 0 bytes");

  const BodyTable c = read_body_csv(from_c), csharp = read_body_csv(from_csharp);
  EXPECT_EQ(csharp.header, c.header);
  ASSERT_GT(c.rows.size(), 100u);
  ASSERT_EQ(csharp.rows.size(), c.rows.size());
  const size_t columns = 2 + 22 * 3 + 22 * 4 + 3 + 4;
  double worst = 0;
  for (size_t t = 0; t < c.rows.size(); ++t) {
    ASSERT_EQ(c.rows[t].size(), columns) << "replay.c row " << t;
    ASSERT_EQ(csharp.rows[t].size(), columns) << "ReplayCheck row " << t;
    for (size_t k = 0; k < columns; ++k) worst = std::max(worst, std::abs(csharp.rows[t][k] - c.rows[t][k]));
  }
  std::printf("%zu bodies; largest difference between C and C#: %.3g\n", c.rows.size(), worst);
  EXPECT_LE(worst, 1e-6);
}

TEST(CSharpBinding, ReportsAMissingModelWithItsPath) {
  const std::string skip = why_no_csharp();
  if (!skip.empty()) GTEST_SKIP() << skip;
  TempDir dir;
  const std::string missing = dir.file("missing.sage");
  const std::string recording = std::string(SAGE_SOURCE_DIR) + "/examples/walk-elderly.csv";
  auto run = sage::test::run_command(
      replay_check(quoted(missing) + " " + quoted(recording) + " " + quoted(dir.file("out.csv"))));
  EXPECT_EQ(run.exit_code, 1) << run.out;
  EXPECT_CONTAINS(run.out, "Tracker: File: ");
  EXPECT_CONTAINS(run.out, missing);
  EXPECT_EQ(run.out.find("FAILED"), std::string::npos) << run.out;  // its own checks passed
}

}  // namespace
