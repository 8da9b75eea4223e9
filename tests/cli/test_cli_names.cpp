// One way to say each thing: every command's --help shows -i,--input / -o,--output / --world /
// --prediction / --precision, and the earlier spellings still parse, to the same result, but
// are not shown.
#include <gtest/gtest.h>

#include <fstream>
#include <regex>
#include <sstream>
#include <string>

#include "cli_fixture.h"

namespace {

using sage::test::EvalCli;
using sage::test::run_command;
using sage::test::sage_binary;

std::string help(const std::string& command) {
  auto r = run_command(sage_binary() + " " + command + " --help");
  EXPECT_EQ(r.exit_code, 0) << r.out;
  return r.out;
}

// Whether `text` names the option `name` (not as the start of a longer one: --out in --output).
bool names(const std::string& text, const std::string& name) {
  return std::regex_search(text, std::regex("(^|[\\s,\\[])" + name + "($|[\\s,=\\]])"));
}

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

TEST(CliNames, HelpShowsTheNewNamesAndHidesTheOld) {
  struct Case {
    std::string command;
    std::vector<std::string> shown, hidden;
  };
  // None of these commands shows a positional argument any more: their old positional
  // inputs are hidden spellings of -i,--input.
  const std::vector<Case> cases = {
      {"infer", {"-i,--input", "-o,--output", "--world", "--steps"}, {"--frame"}},
      {"calibrate", {"-i,--input", "-o,--output", "--world"}, {"--frame"}},
      {"record", {"-i,--input", "-o,--output"}, {"--out"}},
      {"render", {"-i,--input", "-o,--output", "--prediction", "--frame"}, {"--out", "--pred"}},
      {"metrics", {"--gt", "--prediction"}, {"--data"}},
      {"inspect", {"-i,--input"}, {}},
      {"import-official", {"-i,--input", "-o,--output", "--precision"}, {"--half"}},
      {"train all", {"--precision", "--data"}, {"--full-precision"}},
      {"prepare bvh", {"-i,--input", "-o,--output"}, {"--in", "--out"}},
      {"eval", {"--prediction-dir", "--data", "--steps"}, {"--predictions"}},
  };
  for (const auto& c : cases) {
    const std::string text = help(c.command);
    for (const auto& name : c.shown)
      EXPECT_TRUE(names(text, name)) << c.command << " lacks " << name << ":\n" << text;
    for (const auto& name : c.hidden)
      EXPECT_FALSE(names(text, name)) << c.command << " shows " << name << ":\n" << text;
    EXPECT_EQ(text.find("Positionals:"), std::string::npos) << c.command << ":\n" << text;
  }
  // view's motions stay positional (many files); its output is -o,--output.
  const std::string view = help("view");
  EXPECT_TRUE(names(view, "-o,--output")) << view;
  EXPECT_FALSE(names(view, "--out")) << view;
  EXPECT_NE(view.find("Positionals:"), std::string::npos) << view;
}

TEST_F(EvalCli, OldSpellingsGiveTheSameFiles) {
  const std::string seq = data_dir + "/A/seq0.npz";
  const std::string b = sage_binary() + " ";
  auto now = run_command(b + "record -i " + seq + " -o " + dir.file("new.csv") + " --seconds 0.2");
  auto before = run_command(b + "record " + seq + " --out " + dir.file("old.csv") + " --seconds 0.2");
  ASSERT_EQ(now.exit_code, 0) << now.out;
  ASSERT_EQ(before.exit_code, 0) << before.out;
  EXPECT_FALSE(read_text(dir.file("new.csv")).empty());
  EXPECT_EQ(read_text(dir.file("new.csv")), read_text(dir.file("old.csv")));

  // The recording's world, said both ways.
  const std::string model = " --model " + model_path + " --init-noise-sigma 0 --no-ik --no-foot-lock";
  auto world = run_command(b + "infer -i " + dir.file("new.csv") + " -o " + dir.file("world.npy") + model +
                           " --world amass");
  auto frame = run_command(b + "infer --input " + dir.file("new.csv") + " --output " + dir.file("frame.npy") +
                           model + " --frame amass");
  ASSERT_EQ(world.exit_code, 0) << world.out;
  ASSERT_EQ(frame.exit_code, 0) << frame.out;
  EXPECT_EQ(read_text(dir.file("world.npy")), read_text(dir.file("frame.npy")));

  auto predicted = run_command(b + "infer -i " + seq + " -o " + dir.file("seq.npy") + model);
  ASSERT_EQ(predicted.exit_code, 0) << predicted.out;
  auto gt = run_command(b + "metrics --gt " + seq + " --prediction " + dir.file("seq.npy") + " --json " +
                        dir.file("gt.json"));
  auto data = run_command(b + "metrics --data " + seq + " --prediction " + dir.file("seq.npy") + " --json " +
                          dir.file("data.json"));
  ASSERT_EQ(gt.exit_code, 0) << gt.out;
  ASSERT_EQ(data.exit_code, 0) << data.out;
  EXPECT_CONTAINS(read_text(dir.file("gt.json")), "mpjpe");
  EXPECT_EQ(read_text(dir.file("gt.json")), read_text(dir.file("data.json")));

  auto named = run_command(b + "inspect -i " + seq);
  auto positional = run_command(b + "inspect " + seq);
  ASSERT_EQ(named.exit_code, 0) << named.out;
  EXPECT_EQ(named.out, positional.out);
}

TEST_F(EvalCli, ARequiredOptionIsNamedByItsNewSpelling) {
  auto r = run_command(sage_binary() + " record -i " + data_dir + "/A/seq0.npz");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_CONTAINS(r.out, "--output is required");
  auto precision = run_command(sage_binary() + " train all --run " + dir.file("run") + " --data " + data_dir +
                               " --precision float8");
  EXPECT_NE(precision.exit_code, 0);
  EXPECT_CONTAINS(precision.out, "--precision");
  EXPECT_CONTAINS(precision.out, "float8");
}

}  // namespace
