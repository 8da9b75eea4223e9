// Hostile and careless inputs to the `sage` commands, end to end: outputs that would replace
// an input, paths leading out of a folder, model configurations and recordings of numbers no
// real input has, names that are terminal escapes or HTML, and what each command says.
#include <gtest/gtest.h>
#include <zlib.h>

#include <chrono>
#include <filesystem>
#include <fstream>

#include <nlohmann/json.hpp>

#include "cli_fixture.h"
#include "io/model_file.h"
#include "test_util.h"

namespace {

namespace fs = std::filesystem;
using sage::test::EvalCli;
using sage::test::read_bytes;
using sage::test::run_command;
using sage::test::sage_binary;

// A tracker recording (AMASS frame, metres) of `rows` frames at 60 fps standing still: the
// head at (0, 0, head_z), the wrists `span` apart at 1.4 m.
std::string standing_csv(double head_z, double span, int rows = 30) {
  std::string csv = "timestamp";
  for (const char* t : {"head", "left", "right"})
    for (const char* c : {"px", "py", "pz", "qx", "qy", "qz", "qw"}) csv += std::string(",") + t + "_" + c;
  csv += "\n";
  char row[512];
  for (int i = 0; i < rows; ++i) {
    std::snprintf(row, sizeof row, "%.6f,0,0,%.17g,0,0,0,1,%.17g,0,1.4,0,0,0,1,%.17g,0,1.4,0,0,0,1\n",
                  i / 60.0, head_z, span / 2, -span / 2);
    csv += row;
  }
  return csv;
}

// A BVH of three joints, two frames; `root` names the root joint.
std::string small_bvh(const std::string& root) {
  return "HIERARCHY\nROOT " + root +
         "\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
         " JOINT Spine\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
         "  JOINT Head\n  {\n   OFFSET 0 10 0\n   CHANNELS 3 Zrotation Xrotation Yrotation\n"
         "   End Site\n   {\n    OFFSET 0 5 0\n   }\n  }\n }\n}\n"
         "MOTION\nFrames: 2\nFrame Time: 0.0333333\n"
         "0 90 0 0 0 0 0 0 0 0 0 0\n1 90 0 0 10 0 0 5 0 0 0 5\n";
}

void write_gzip(const std::string& path, const std::string& data) {
  gzFile gz = gzopen(path.c_str(), "wb");
  ASSERT_NE(gz, nullptr);
  ASSERT_EQ(gzwrite(gz, data.data(), unsigned(data.size())), int(data.size()));
  gzclose(gz);
}

class HostileCli : public EvalCli {
 protected:
  sage::test::CommandResult sage(const std::string& args) { return run_command(sage_binary() + " " + args); }
  // The fixture's model with its configuration's `field` of model.diffusion set to `value`.
  std::string model_with(const std::string& field, const nlohmann::json& value) {
    sage::io::ModelFile file = sage::io::load_model_file(model_path);
    nlohmann::json config = nlohmann::json::parse(file.config_json);
    config["model"]["diffusion"][field] = value;
    file.config_json = config.dump();
    const std::string path = dir.file(field + ".sage");
    sage::io::save_model_file(path, file);
    return path;
  }
};

TEST_F(HostileCli, EvalNeverWritesOverItsData) {
  const std::string seq = data_dir + "/A/seq0.npz", manifest = data_dir + "/manifest.json";
  const std::string seq_bytes = read_bytes(seq), manifest_bytes = read_bytes(manifest);
  const std::string eval = "eval --model " + model_path + " --data " + data_dir + " --steps 1 ";
  const std::pair<std::string, std::string> cases[] = {
      {"--json " + seq, "--json " + seq + ": is an input of this command (" + seq + ")"},
      {"--json " + manifest, "--json " + manifest + ": is an input of this command"},
      {"--json-ik " + seq, "--json-ik " + seq + ": is an input of this command"},
      {"--json-locks " + seq, "--json-locks " + seq + ": is an input of this command"},
  };
  for (const auto& [option, message] : cases) {
    auto r = sage(eval + option);
    EXPECT_EQ(r.exit_code, 1) << option;
    EXPECT_NE(r.out.find(message), std::string::npos) << r.out;
  }
  EXPECT_EQ(read_bytes(seq), seq_bytes);
  EXPECT_EQ(read_bytes(manifest), manifest_bytes);
}

TEST_F(HostileCli, ManifestEntriesLeadingOutOfTheFolderAreRefused) {
  const std::string predictions = dir.file("predictions");
  for (const std::string& path :
       {std::string("../escaped.npz"), dir.file("absolute.npz"), std::string("A/../../escaped.npz")}) {
    nlohmann::json manifest = {
        {"sequences", {{{"path", "A/seq0.npz"}, {"split", "test"}}, {{"path", path}, {"split", "test"}}}}};
    std::ofstream(data_dir + "/manifest.json") << manifest.dump();
    auto r = sage("eval --model " + model_path + " --data " + data_dir + " --steps 1 --predictions " +
                  predictions);
    EXPECT_EQ(r.exit_code, 1) << r.out;
    EXPECT_NE(r.out.find(data_dir + "/manifest.json[sequences.1].path: '" + path + "' leads outside " +
                         data_dir + "; expected a path relative to it"),
              std::string::npos)
        << r.out;
  }
  EXPECT_FALSE(fs::exists(dir.file("escaped.npy")));
  EXPECT_FALSE(fs::exists(predictions));
}

TEST_F(HostileCli, PrepareNeverWritesOverItsInputs) {
  const std::string takes = dir.file("takes"), take = takes + "/walk.bvh.gz";
  fs::create_directories(takes);
  write_gzip(take, small_bvh("Hips"));
  const std::string bytes = read_bytes(take);
  auto r = sage("prepare bvh --in " + takes + " --out " + takes + " --manifest walk.bvh.gz");
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(r.out.find("--manifest " + take + ": is an input of this command (" + take + ")"),
            std::string::npos)
      << r.out;
  EXPECT_EQ(read_bytes(take), bytes);
}

TEST_F(HostileCli, PrepareFailsWhenNothingIsWritten) {
  const std::string takes = dir.file("takes"), out = dir.file("prepared");
  fs::create_directories(takes);
  std::ofstream(takes + "/broken.bvh") << "HIERARCHY\nROOT\n";
  auto r = sage("prepare bvh --in " + takes + " --out " + out);
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(r.out.find("skipped " + takes + "/broken.bvh: "), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("manifest not written (no sequence)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("sage: error: " + out +
                       ": no sequence written: every input was skipped (reasons above); no manifest written"),
            std::string::npos)
      << r.out;
  EXPECT_FALSE(fs::exists(out + "/manifest.json"));
}

// A configuration asking 1000 DDIM steps made 60 frames take 90 s, one with a noise of 1e308
// wrote NaN: both are refused at once, naming the field.
TEST_F(HostileCli, ModelSamplingSettingsBeyondARealModelAreRefused) {
  const std::string rec = dir.file("rec.csv");
  std::ofstream(rec) << standing_csv(1.6, 0.5, 60);
  const std::pair<std::string, std::string> cases[] = {
      {model_with("inference_steps", 1000),
       "model.diffusion.inference_steps: 1000 is beyond the limit of 50 (the paper samples with 5)"},
      {model_with("init_noise_sigma", 1e308),
       "model.diffusion.init_noise_sigma: expected a value in [0, 10] (the paper samples with 0.01), got "
       "1e+308"},
  };
  for (const auto& [model, message] : cases) {
    const auto start = std::chrono::steady_clock::now();
    auto r = sage("infer --model " + model + " --input " + rec + " --output " + dir.file("out.npz"));
    EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 20);
    EXPECT_EQ(r.exit_code, 1) << r.out;
    EXPECT_NE(r.out.find(model), std::string::npos) << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << r.out;
  }
  EXPECT_FALSE(fs::exists(dir.file("out.npz")));
}

TEST_F(HostileCli, RecordingPositionsBeyond1e4MetresAreRefused) {
  const std::string csv = dir.file("far.csv"), json = dir.file("far.json");
  std::ofstream(csv) << standing_csv(1e22, 0.5);
  auto r = sage("infer --model " + model_path + " --input " + csv + " --output " + dir.file("out.npy"));
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(
      r.out.find(csv + ":2: head_pz = 1e+22 m is beyond the 10000 m a tracked position may lie from the "
                       "origin (metres expected)"),
      std::string::npos)
      << r.out;
  std::string frames;
  for (int i = 0; i < 2; ++i)
    frames += std::string(i ? "," : "") + "{\"t\": " + std::to_string(i / 60.0) +
              ", \"head\": {\"position\": [0, 1.6, 0], \"orientation\": [0, 0, 0, 1]}, "
              "\"left\": {\"position\": [-2e4, 1.1, 0], \"orientation\": [0, 0, 0, 1]}, "
              "\"right\": {\"position\": [0.3, 1.1, 0], \"orientation\": [0, 0, 0, 1]}}";
  std::ofstream(json) << "{\"frame\": \"openxr\", \"frames\": [" + frames + "]}";
  r = sage("infer --model " + model_path + " --input " + json + " --output " + dir.file("out.npy"));
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(r.out.find(json + "[frames.0]: left_px = -20000 m is beyond the 10000 m"), std::string::npos)
      << r.out;
  EXPECT_FALSE(fs::exists(dir.file("out.npy")));
}

TEST_F(HostileCli, InferNamesTheInputsItTakes) {
  const std::string rec = dir.file("rec.csv.gz"), text = dir.file("rec.txt");
  write_gzip(rec, standing_csv(1.6, 0.5));
  auto r = sage("-q infer --model " + model_path + " --input " + rec + " --output " + dir.file("out.npy"));
  EXPECT_EQ(r.exit_code, 0) << r.out;
  EXPECT_TRUE(fs::exists(dir.file("out.npy")));
  std::ofstream(text) << standing_csv(1.6, 0.5);
  r = sage("infer --model " + model_path + " --input " + text + " --output " + dir.file("out.npy"));
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(r.out.find(text + ": unknown input format '.txt': expected a tracker recording (.csv or .json, "
                              "gzipped too: .csv.gz), sparse features (.npy) or a prepared sequence (.npz)"),
            std::string::npos)
      << r.out;
}

// Calibration writes no body file its readers refuse: a head 5.5 m up, wrists 9 m apart.
TEST_F(HostileCli, CalibrateWritesOnlyBodiesItsReadersTake) {
  const std::string seq = data_dir + "/A/seq0.npz", body = dir.file("body.json");
  const std::string calibrate =
      "calibrate --model " + model_path + " --skeleton " + seq + " -o " + body + " ";
  const std::string tall = dir.file("tall.csv"), wide = dir.file("wide.csv"), fine = dir.file("fine.csv");
  std::ofstream(tall) << standing_csv(5.5, 0.5);
  std::ofstream(wide) << standing_csv(1.6, 9.0);
  std::ofstream(fine) << standing_csv(1.6, 0.5);
  auto r = sage(calibrate + tall);
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(r.out.find(tall + ": the tracked head is 5.500 m above the floor"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("outside [0.2, 3] (is the floor at height 0 and the user standing?)"),
            std::string::npos)
      << r.out;
  r = sage(calibrate + wide);
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(r.out.find(wide + ": the wrists are 9.000 m apart"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(body));
  r = sage(calibrate + fine);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  r = sage("-q infer --model " + model_path + " --input " + fine + " --skeleton " + seq + " --body " + body +
           " --output " + dir.file("fitted.npz"));
  EXPECT_EQ(r.exit_code, 0) << r.out;  // what calibrate writes, infer reads

  const std::pair<std::string, std::string> seconds[] = {
      {"1e308", "--seconds: expected 0 to 86400 seconds (0: all), got 1e308"},
      {"-1", "--seconds: expected 0 to 86400 seconds (0: all), got -1"},
  };
  for (const auto& [value, message] : seconds) {
    r = sage(calibrate + fine + " --seconds " + value);
    EXPECT_NE(r.exit_code, 0) << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << r.out;
  }
}

TEST_F(HostileCli, InspectShowsControlCharactersEscaped) {
  const std::string bvh = dir.file("escape.bvh");
  std::ofstream(bvh) << small_bvh("Hips\x1b]0;owned\x07\x1b[2J");
  auto r = sage("inspect " + bvh);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("joints    3: Hips\\x1b]0;owned\\x07\\x1b[2J, Spine, Head"), std::string::npos)
      << r.out;
  EXPECT_EQ(r.out.find('\x1b'), std::string::npos);
}

// A file named <!--<script>x.bvh gave a blank page; a name that is no UTF-8, a raw JSON error.
TEST_F(HostileCli, ViewPagesHoldAnyFileName) {
  const std::pair<std::string, std::string> cases[] = {
      {"<!--<script>x.bvh", "\\u003c!--\\u003cscript>x"},
      {"<script><!--x.bvh", "\\u003cscript>\\u003c!--x"},
      {"caf\xe9.bvh", "caf\xef\xbf\xbd"},  // U+FFFD for the byte that is no UTF-8
  };
  for (const auto& [name, shown] : cases) {
    const std::string bvh = dir.file(name), html = dir.file("page.html");
    std::ofstream(bvh) << small_bvh("Hips");
    auto r = sage("-q view '" + bvh + "' -o " + html);
    ASSERT_EQ(r.exit_code, 0) << name << ": " << r.out;
    const std::string page = read_bytes(html);
    const size_t data = page.find("\"tracks\"");
    ASSERT_NE(data, std::string::npos);
    const size_t end = page.find("</script>", data);
    ASSERT_NE(end, std::string::npos);
    const std::string json = page.substr(data, end - data);
    EXPECT_EQ(json.find('<'), std::string::npos) << json.substr(0, 300);
    EXPECT_NE(json.find(shown), std::string::npos) << json.substr(0, 300);
  }
}

}  // namespace
