// sage eval, sage metrics and sage infer's recording inputs and motion outputs, end to end on
// a tiny random model and synthetic prepared sequences.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cctype>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>

#include <nlohmann/json.hpp>

#include "core/files.h"
#include "data/sequence.h"
#include "engine/calibration.h"
#include "eval/export.h"
#include "geometry/ik.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "io/bvh.h"
#include "io/model_file.h"
#include "io/npy.h"
#include "io/recording.h"
#include "engine/config.h"
#include "model/model_loading.h"
#include "render/motion.h"
#include "cli_fixture.h"
#include "hostile_npz.h"
#include "test_util.h"

namespace {

using sage::test::EvalCli;
using sage::test::kTinyModel;
using sage::test::make_sequence;
using sage::test::rest_joints;
using sage::test::run_command;
using sage::test::sage_binary;
using sage::test::TempDir;

TEST_F(EvalCli, EvalWritesEveryMetricPerSequenceAndSource) {
  auto json_path = dir.file("report.json");
  auto r = run_command(sage_binary() + " -q eval --model " + model_path + " --data " + data_dir + " --json " +
                       json_path + " --init-noise-sigma 0 --steps 2");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("mpjpe (cm)"), std::string::npos) << r.out;
  auto j = nlohmann::json::parse(sage::test::read_bytes(json_path));
  EXPECT_EQ(j["summary"]["sequences"], 2);  // the test split
  EXPECT_EQ(j["settings"]["steps"], 2);
  for (const char* key : {"mpjre", "upperre", "lowerre", "mpjpe", "mpjve", "handpe", "upperpe", "lowerpe",
                          "rootpe", "pred_jitter", "gt_jitter"}) {
    ASSERT_TRUE(j["summary"][key].is_number()) << key;
    EXPECT_GE(j["summary"][key].get<double>(), 0) << key;
  }
  EXPECT_TRUE(j["by_source"].contains("A"));
  EXPECT_TRUE(j["by_source"].contains("B"));
  // a random model is far from the truth
  EXPECT_GT(j["summary"]["mpjre"].get<double>(), 1.0);

  auto bad =
      run_command(sage_binary() + " eval --model " + model_path + " --data " + data_dir + " --window 10");
  EXPECT_EQ(bad.exit_code, 1);
  EXPECT_NE(bad.out.find("trained with a window of 20 frames"), std::string::npos) << bad.out;
}

TEST_F(EvalCli, PredictionsWrittenByEvalScoreTheSameUnderSageMetrics) {
  const std::string report_path = dir.file("report.json"), frames = dir.file("frames");
  auto r = run_command(sage_binary() + " -q eval --model " + model_path + " --data " + data_dir + " --json " +
                       report_path + " --predictions " + frames + " --init-noise-sigma 0 --steps 2");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto report = nlohmann::json::parse(sage::test::read_bytes(report_path));
  ASSERT_EQ(report["sequences"].size(), 2u);
  for (const auto& sequence : report["sequences"]) {
    const std::string relative = sequence["path"];  // e.g. A/seq0.npz
    const std::string npy = frames + "/" + relative.substr(0, relative.size() - 4) + ".npy";
    auto written = sage::io::read_npy(npy);
    EXPECT_EQ(written.dtype, "<f4") << npy;
    EXPECT_EQ(written.shape, (std::vector<int64_t>{sequence["frames"].get<int64_t>(), 132})) << npy;
    const std::string scored = dir.file("scored.json");
    auto m = run_command(sage_binary() + " -q metrics --data " + data_dir + "/" + relative +
                         " --prediction " + npy + " --json " + scored);
    ASSERT_EQ(m.exit_code, 0) << m.out;
    auto again = nlohmann::json::parse(sage::test::read_bytes(scored))["summary"];
    for (const char* key : {"mpjpe", "mpjre", "lowerpe", "pred_jitter"})
      EXPECT_NEAR(again[key].get<double>(), sequence[key].get<double>(),
                  1e-4 * (1 + sequence[key].get<double>()))
          << relative << " " << key;
  }
}

TEST_F(EvalCli, MetricsOfTheTruthAreZeroAndMismatchesFailClearly) {
  auto seq_path = data_dir + "/A/seq0.npz";
  auto seq = sage::data::read_sequence(seq_path);
  auto pred = dir.file("pred.npy");
  sage::io::write_npy(pred, seq.rotation_local);
  auto json_path = dir.file("m.json");
  auto r = run_command(sage_binary() + " metrics --data " + seq_path + " --prediction " + pred + " --json " +
                       json_path);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto j = nlohmann::json::parse(sage::test::read_bytes(json_path));
  EXPECT_LT(j["summary"]["mpjpe"].get<double>(), 1e-3);
  EXPECT_LT(j["summary"]["mpjre"].get<double>(), 1e-3);
  // the truth's own feet: the same skating and heights, every contact agreed
  for (const char* key : {"foot_skate", "contact", "penetration", "float_bob", "foot_height"})
    EXPECT_NEAR(j["summary"][std::string("pred_") + key].get<double>(),
                j["summary"][std::string("gt_") + key].get<double>(), 1e-3)
        << key;
  EXPECT_DOUBLE_EQ(j["summary"]["contact_precision"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(j["summary"]["contact_recall"].get<double>(), 1.0);
  EXPECT_EQ(j["units"]["gt_foot_skate"], "cm/s");

  sage::io::write_npy(pred, seq.rotation_local.narrow(0, 0, 10));
  auto bad = run_command(sage_binary() + " metrics --data " + seq_path + " --prediction " + pred);
  EXPECT_EQ(bad.exit_code, 1);
  EXPECT_NE(bad.out.find("prediction has 10 frames but the sequence has 24"), std::string::npos) << bad.out;
}

TEST_F(EvalCli, EvalGroupsSequencesByTheirNames) {
  auto json_path = dir.file("grouped.json");
  auto r = run_command(sage_binary() + " -q eval --model " + model_path + " --data " + data_dir + " --json " +
                       json_path + " --init-noise-sigma 0 --steps 2 --split all --group-by 'seq([01])'");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("by group (seq([01]))"), std::string::npos) << r.out;
  auto j = nlohmann::json::parse(sage::test::read_bytes(json_path));
  EXPECT_EQ(j["group_by"], "seq([01])");
  ASSERT_EQ(j["by_group"].size(), 3u) << j["by_group"].dump();
  EXPECT_EQ(j["by_group"]["0"]["sequences"], 1);
  EXPECT_EQ(j["by_group"]["1"]["frames"], 30);
  EXPECT_EQ(j["by_group"]["other"]["frames"], 36);  // B/seq2
  EXPECT_TRUE(j["by_group"]["0"]["pred_foot_skate"].is_number());

  auto bad = run_command(sage_binary() + " eval --model " + model_path + " --data " + data_dir +
                         " --group-by '([a-z'");
  EXPECT_EQ(bad.exit_code, 1);
  EXPECT_NE(bad.out.find("--group-by: '([a-z' is not a regular expression"), std::string::npos) << bad.out;
}

TEST_F(EvalCli, EvalWithIkLocksTheHandsToTheTrackedWrists) {
  auto report = [&](const std::string& flags) {
    auto json_path = dir.file("report" + std::to_string(flags.size()) + ".json");
    auto r = run_command(sage_binary() + " -q eval --model " + model_path + " --data " + data_dir +
                         " --json " + json_path + " --init-noise-sigma 0 --steps 2" + flags);
    EXPECT_EQ(r.exit_code, 0) << r.out;
    return nlohmann::json::parse(sage::test::read_bytes(json_path));
  };
  auto plain = report("");
  auto locked = report(" --ik");
  EXPECT_EQ(plain["settings"]["ik"], false);
  EXPECT_EQ(locked["settings"]["ik"], true);
  // A random network leaves the hands far away; the lock brings them to the tracked wrists as
  // far as the arms reach, and the head rotation makes no position worse at the head.
  const double before = plain["summary"]["handpe"].get<double>();
  const double after = locked["summary"]["handpe"].get<double>();
  EXPECT_GT(before, 10.0);
  EXPECT_LT(after, 0.5 * before);

  // --json-ik: both reports from one inference, equal to the two separate runs.
  const std::string both = dir.file("both.json"), both_ik = dir.file("both-ik.json");
  auto r = run_command(sage_binary() + " eval --model " + model_path + " --data " + data_dir + " --json " +
                       both + " --json-ik " + both_ik + " --init-noise-sigma 0 --steps 2");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  // Each pass's progress reports its own rate: the replay under the lock, which infers nothing,
  // no more than a real one (this tiny model runs some thousands of frames a second).
  const std::regex rate(R"(([0-9]+) frames/s)");
  int rates = 0;
  for (auto m = std::sregex_iterator(r.out.begin(), r.out.end(), rate); m != std::sregex_iterator();
       ++m, ++rates)
    EXPECT_LT(std::stod((*m)[1].str()), 1e6) << r.out;
  EXPECT_GE(rates, 2) << r.out;
  auto one = nlohmann::json::parse(sage::test::read_bytes(both));
  auto one_ik = nlohmann::json::parse(sage::test::read_bytes(both_ik));
  EXPECT_EQ(one_ik["settings"]["ik"], true);
  for (const char* key : {"mpjpe", "handpe", "mpjre", "jitter", "mpjve"}) {
    if (!plain["summary"].contains(key)) continue;
    EXPECT_DOUBLE_EQ(one["summary"][key].get<double>(), plain["summary"][key].get<double>()) << key;
    EXPECT_DOUBLE_EQ(one_ik["summary"][key].get<double>(), locked["summary"][key].get<double>()) << key;
  }
}

// --foot-lock scores the legs as sage infer and the tracker show them; --json-locks gives that
// report (after IK) from the same inference, and --render still predicts after the replays.
TEST_F(EvalCli, EvalWithTheFootLockKeepsTheSolesAboveTheFloor) {
  const std::string plain = dir.file("fl-plain.json"), ik = dir.file("fl-ik.json"),
                    locks = dir.file("fl-locks.json"), separate = dir.file("fl-separate.json");
  auto r = run_command(sage_binary() + " -q eval --model " + model_path + " --data " + data_dir + " --json " +
                       plain + " --json-ik " + ik + " --json-locks " + locks +
                       " --init-noise-sigma 0 --steps 2 --render 1 " + dir.file("fl-worst"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto both = run_command(sage_binary() + " -q eval --model " + model_path + " --data " + data_dir +
                          " --json " + separate + " --ik --foot-lock --init-noise-sigma 0 --steps 2");
  ASSERT_EQ(both.exit_code, 0) << both.out;
  auto a = nlohmann::json::parse(sage::test::read_bytes(plain));
  auto b = nlohmann::json::parse(sage::test::read_bytes(ik));
  auto c = nlohmann::json::parse(sage::test::read_bytes(locks));
  auto d = nlohmann::json::parse(sage::test::read_bytes(separate));
  EXPECT_EQ(c["settings"]["foot_lock"], true);
  EXPECT_EQ(b["settings"]["foot_lock"], false);
  EXPECT_EQ(d["settings"]["foot_lock"], true);
  for (const char* key : {"mpjpe", "handpe", "lowerpe", "pred_penetration", "pred_foot_skate"})
    EXPECT_DOUBLE_EQ(c["summary"][key].get<double>(), d["summary"][key].get<double>()) << key;
  // The foot lock moves only the legs: the hands stay where IK put them, the ground truth is
  // the same, and no prediction's sole goes under the floor.
  EXPECT_DOUBLE_EQ(c["summary"]["handpe"].get<double>(), b["summary"]["handpe"].get<double>());
  EXPECT_DOUBLE_EQ(c["summary"]["gt_foot_skate"].get<double>(), a["summary"]["gt_foot_skate"].get<double>());
  EXPECT_NE(c["summary"]["lowerpe"].get<double>(), b["summary"]["lowerpe"].get<double>());
  EXPECT_DOUBLE_EQ(c["summary"]["pred_penetration"].get<double>(), 0.0);
  EXPECT_TRUE(std::filesystem::exists(dir.file("fl-worst")));

  auto bad = run_command(sage_binary() + " eval --model " + model_path + " --data " + data_dir +
                         " --foot-lock --json-locks " + dir.file("x.json"));
  EXPECT_EQ(bad.exit_code, 1);
  EXPECT_NE(bad.out.find("needs the plain report"), std::string::npos) << bad.out;
}

// Bad numbers and arguments fail at once with the place named, before any work is done.
TEST_F(EvalCli, BadNumbersAndArgumentsFailClearlyBeforeAnyWork) {
  const std::string seq = data_dir + "/B/seq2.npz";
  at::Tensor sparse = sage::data::read_sequence(seq).sparse.clone();
  sparse[3][7] = NAN;
  const std::string nan_input = dir.file("nan.npy");
  sage::test::write_unchecked_npy(nan_input, sparse);
  const std::string out = dir.file("out.npy");
  const std::string b = sage_binary() + " -q ";
  const std::string infer = b + "infer --model " + model_path + " --output " + out + " --input ";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {infer + nan_input, nan_input + ": frame 3 holds NaN, Inf or a value beyond 1e4"},
      {infer + seq + " --init-noise-sigma 1e30", "--init-noise-sigma: Value 1e30 not in range"},
      {infer + seq + " --init-noise-sigma nan", "--init-noise-sigma: expected a finite number, got 'nan'"},
      {b + "eval --model " + model_path + " --data " + data_dir + " --render -1 " + dir.file("r"),
       "--render: expected a positive number of sequences then a folder, got '-1'"},
      {b + "record " + seq + " -o " + dir.file("r.csv") + " --start nan",
       "--start: expected a finite number, got 'nan'"},
      {b + "train vqvae --config " + dir.path() + " --data " + data_dir + " --run " + dir.file("run"),
       dir.path() + ": is a folder; expected a preset name"},
  };
  for (const auto& [command, message] : cases) {
    auto r = run_command(command);
    EXPECT_NE(r.exit_code, 0) << command << "\n" << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << command << "\n" << r.out;
    EXPECT_EQ(r.out.find("Evaluating"), std::string::npos) << r.out;
  }
  EXPECT_FALSE(std::filesystem::exists(out));
}

TEST_F(EvalCli, CommandsNeverOverwriteTheirInputs) {
  const std::string seq = data_dir + "/B/seq2.npz";
  const std::string sparse = dir.file("sparse.npy");
  sage::io::write_npy(sparse, sage::data::read_sequence(seq).sparse);
  const std::string link = dir.file("link.npz");
  std::filesystem::create_symlink(seq, link);
  const std::string b = sage_binary() + " -q ";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {b + "infer --model " + model_path + " --input " + sparse + " --output " + sparse, sparse},
      {b + "record " + seq + " -o " + seq, seq},
      {b + "record " + seq + " -o " + link, seq},  // through a link
      {b + "metrics --data " + seq + " --prediction " + sparse + " --json " + sparse, sparse},
      {b + "eval --model " + model_path + " --data " + data_dir + " --json " + model_path, model_path},
      {b + "view " + seq + " -o " + seq, seq},
  };
  for (const auto& [command, input] : cases) {
    const std::string before = sage::test::read_bytes(input);
    auto r = run_command(command);
    EXPECT_EQ(r.exit_code, 1) << command << "\n" << r.out;
    EXPECT_NE(r.out.find("is an input of this command"), std::string::npos) << command << "\n" << r.out;
    EXPECT_EQ(sage::test::read_bytes(input), before) << command;
  }
}

TEST_F(EvalCli, InferFromARecordingToBvhAndNpz) {
  auto seq_path = data_dir + "/B/seq2.npz";
  auto rec = dir.file("rec.csv");
  const int64_t T = write_observed_recording(seq_path, rec);

  auto bvh = dir.file("out.bvh");
  auto r = run_command(sage_binary() + " -q infer --model " + model_path + " --input " + rec +
                       " --frame amass --output " + bvh + " --skeleton " + seq_path);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto motion = sage::io::read_bvh(bvh);
  EXPECT_EQ(motion.num_frames(), T);

  auto npz = dir.file("out.npz");
  r = run_command(sage_binary() + " -q infer --model " + model_path + " --input " + rec + " --output " + npz +
                  " --skeleton " + seq_path);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto archive = sage::io::read_npz(npz);
  EXPECT_EQ(sage::io::npz_get(archive, "poses", npz).shape, (std::vector<int64_t>{T, 66}));

  auto missing = run_command(sage_binary() + " infer --model " + model_path + " --input " + rec +
                             " --output " + dir.file("x.bvh"));
  EXPECT_EQ(missing.exit_code, 1);
  EXPECT_NE(missing.out.find("give --skeleton"), std::string::npos) << missing.out;
}

// `sage calibrate` measures a standing user; `sage infer --body` places the motion on the body
// scaled by what it measured.
TEST_F(EvalCli, CalibrateFitsTheBodyToTheUser) {
  auto seq_path = data_dir + "/B/seq2.npz";
  auto rec = dir.file("standing.csv");
  const int64_t T = 30;
  auto rotations = at::eye(3, at::kDouble).expand({T, 3, 3, 3}).contiguous();
  auto positions = at::tensor({0.0, 0.0, 1.40, 0.2, 0.0, 0.9, -0.2, 0.0, 0.9}, at::kDouble)
                       .view({1, 3, 3})
                       .expand({T, 3, 3})
                       .contiguous();
  sage::io::write_recording_csv(rec, rotations, positions, 60);
  auto body = dir.file("body.json");
  auto r = run_command(sage_binary() + " calibrate " + rec + " -o " + body + " --model " + model_path +
                       " --skeleton " + seq_path);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("arms: not measured"), std::string::npos) << r.out;
  std::ifstream in(body);
  const auto doc = nlohmann::json::parse(in);
  auto skeleton = sage::eval::read_skeleton(seq_path);
  const double model_head = sage::engine::standing_head_height(sage::geo::body_of(skeleton));
  const double scale = doc["scale"].get<double>();
  EXPECT_NEAR(doc["head_height_m"].get<double>(), 1.40, 1e-6);
  EXPECT_NEAR(scale, doc["head_height_m"].get<double>() / model_head, 1e-9);
  EXPECT_EQ(doc["arm_scale"].get<double>(), scale);
  EXPECT_EQ(doc["source"], rec);

  auto plain = dir.file("plain.npz"), fitted = dir.file("fitted.npz");
  r = run_command(sage_binary() + " infer --model " + model_path + " --input " + rec + " --output " + plain +
                  " --skeleton " + seq_path);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("sage calibrate and --body fit the body"), std::string::npos) << r.out;
  r = run_command(sage_binary() + " infer --model " + model_path + " --input " + rec + " --output " + fitted +
                  " --skeleton " + seq_path + " --body " + body);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("tracked points: head 0.0 mm"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("feet: the lower foot joint"), std::string::npos) << r.out;
  auto offsets = [](const std::string& path) {
    return sage::io::npz_get(sage::io::read_npz(path), "skeleton_offsets", path).tensor.to(at::kDouble);
  };
  EXPECT_LT((offsets(fitted) - scale * offsets(plain)).abs().max().item<double>(), 1e-9);

  sage::write_file_atomic(body, "{\"scale\": -1, \"arm_scale\": 1}");
  r = run_command(sage_binary() + " infer --model " + model_path + " --input " + rec + " --output " + fitted +
                  " --skeleton " + seq_path + " --body " + body);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find(body + "[scale]"), std::string::npos) << r.out;
  r = run_command(sage_binary() + " calibrate " + rec + " -o " + rec + " --model " + model_path +
                  " --skeleton " + seq_path);
  EXPECT_EQ(r.exit_code, 1);  // never overwrites its input
}

// A recording with an hour-long gap: two segments, each inferred with its motion history
// restarted (as the tracker restarts), so the second equals that part inferred alone.
TEST_F(EvalCli, InferRestartsTheMotionAfterALongGap) {
  auto part = dir.file("part.csv");
  const int64_t T = write_observed_recording(data_dir + "/B/seq2.npz", part);
  // part.csv again, an hour later, after itself.
  std::ifstream in(part);
  std::string line, shifted;
  while (std::getline(in, line)) {
    const size_t comma = line.find(',');
    if (line.empty() || !std::isdigit(static_cast<unsigned char>(line[0])) || comma == std::string::npos)
      continue;  // comments and the header
    char stamp[64];
    std::snprintf(stamp, sizeof stamp, "%.9f", 3600.0 + std::stod(line.substr(0, comma)));
    shifted += stamp + line.substr(comma) + "\n";
  }
  auto whole = dir.file("gap.csv");
  std::ifstream again(part);
  std::ofstream(whole) << again.rdbuf() << shifted;

  auto out_part = dir.file("part.npy"), out_whole = dir.file("gap.npy");
  auto r = run_command(sage_binary() + " infer --model " + model_path + " --input " + whole + " --output " +
                       out_whole);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("gap of 3599.4"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("(" + std::to_string(2 * T) + " frames in 2 segments"), std::string::npos) << r.out;
  r = run_command(sage_binary() + " -q infer --model " + model_path + " --input " + part + " --output " +
                  out_part);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto both = sage::io::read_npy(out_whole).tensor, alone = sage::io::read_npy(out_part).tensor;
  ASSERT_EQ(both.size(0), 2 * T);
  EXPECT_TRUE(at::allclose(both.slice(0, T), alone, 1e-5, 1e-5));
  EXPECT_TRUE(at::allclose(both.slice(0, 0, T), alone, 1e-5, 1e-5));
}

}  // namespace

namespace {

TEST_F(EvalCli, EvalRendersTheWorstSequences) {
  auto out = dir.file("worst");
  auto r = run_command(sage_binary() + " -q eval --model " + model_path + " --data " + data_dir +
                       " --init-noise-sigma 0 --steps 1 --render 1 " + out);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  // Two test sequences, one rendered: the one with the larger MPJPE, ranked first.
  std::vector<std::string> gifs;
  for (const auto& e : std::filesystem::directory_iterator(out)) gifs.push_back(e.path().filename());
  ASSERT_EQ(gifs.size(), 1u);
  EXPECT_EQ(gifs[0].rfind("1_seq", 0), 0u) << gifs[0];
  EXPECT_EQ(sage::test::read_bytes(out + "/" + gifs[0]).substr(0, 6), "GIF89a");

  auto bad = run_command(sage_binary() + " eval --model " + model_path + " --data " + data_dir +
                         " --render many " + out);
  EXPECT_EQ(bad.exit_code, 1);
  EXPECT_NE(bad.out.find("--render"), std::string::npos) << bad.out;
}

TEST_F(EvalCli, RecordWritesTheObservedJointsOfASequence) {
  auto seq_path = data_dir + "/B/seq2.npz";
  auto seq = sage::data::read_sequence(seq_path);  // 36 frames at 60 fps
  auto rec = dir.file("rec.csv");
  auto r =
      run_command(sage_binary() + " record " + seq_path + " --out " + rec + " --start 0.1 --seconds 0.25");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("15 frames"), std::string::npos) << r.out;
  auto recording = sage::io::read_recording(rec);
  ASSERT_EQ(recording.num_frames(), 15);
  // Frame 6 onwards of the sequence: the head is joint 15, the wrists 20 and 21.
  auto expected = seq.joints_world.narrow(0, 6, 15).to(at::kDouble);
  EXPECT_TRUE(at::allclose(recording.positions.select(1, 0), expected.select(1, 15), 0, 1e-5));
  EXPECT_TRUE(at::allclose(recording.positions.select(1, 2), expected.select(1, 21), 0, 1e-5));

  auto late = run_command(sage_binary() + " record " + seq_path + " --out " + rec + " --start 9");
  EXPECT_EQ(late.exit_code, 1);
  EXPECT_NE(late.out.find("past its end"), std::string::npos) << late.out;
}

TEST_F(EvalCli, InferPlacesBvhOutputsOnTheModelsOwnSkeleton) {
  // A model whose meta carries a body: .bvh needs no --skeleton, and the BVH has that body.
  auto file = sage::io::load_model_file(model_path);
  at::Tensor offsets = rest_joints();
  auto skeleton = sage::geo::smpl::skeleton_from_rest_joints(offsets);
  nlohmann::json rows = nlohmann::json::array();
  for (int j = 0; j < 22; ++j)
    rows.push_back({skeleton.offsets[j][0].item<double>(), skeleton.offsets[j][1].item<double>(),
                    skeleton.offsets[j][2].item<double>()});
  file.meta_json = nlohmann::json{{"skeleton_offsets", rows}}.dump();
  auto with_body = dir.file("with-body.sage");
  sage::io::save_model_file(with_body, file);

  auto seq_path = data_dir + "/A/seq0.npz";
  auto sparse = dir.file("sparse.npy");
  sage::io::write_npy(sparse, sage::data::read_sequence(seq_path).sparse);
  auto bvh = dir.file("out.bvh");
  auto r = run_command(sage_binary() + " -q infer --model " + with_body + " --input " + sparse +
                       " --output " + bvh + " --init-noise-sigma 0");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto motion = sage::io::read_bvh(bvh);
  EXPECT_EQ(motion.num_frames(), 24);
  // The bones have the model's lengths (the writer may turn the axes, not the lengths).
  for (int j : {4, 18}) {
    const sage::io::BvhJoint* joint = nullptr;
    for (const auto& candidate : motion.joints)
      if (candidate.name == sage::geo::smpl::kJointNames[size_t(j)]) joint = &candidate;
    ASSERT_NE(joint, nullptr) << j;
    const double length =
        std::sqrt(joint->offset[0] * joint->offset[0] + joint->offset[1] * joint->offset[1] +
                  joint->offset[2] * joint->offset[2]);
    EXPECT_NEAR(length, skeleton.offsets[j].norm().item<double>(), 1e-5) << j;
  }
}

// `sage render`'s loader places a prediction BVH where its sequence is: metres (not scaled to a
// 1.7 m body), the head on the sequence's observed head; a BVH carries no tracked points.
TEST_F(EvalCli, RenderPlacesAPredictionBvhWhereItsSequenceIs) {
  auto seq_path = data_dir + "/A/seq0.npz";
  auto bvh = dir.file("pred.bvh");
  auto r = run_command(sage_binary() + " -q infer --model " + model_path + " --input " + seq_path +
                       " --output " + bvh + " --skeleton " + seq_path);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto motions = sage::render::load_motions({bvh}, seq_path);
  ASSERT_EQ(motions.size(), 2u);
  const auto& truth = motions[0];
  const auto& prediction = motions[1];
  EXPECT_TRUE(prediction.tracked.empty());
  ASSERT_EQ(prediction.joints.size(0), truth.joints.size(0));
  auto sequence = sage::data::read_sequence(seq_path);
  auto head = sequence.head_transform.to(at::kDouble).select(-1, 3).narrow(-1, 0, 3);
  ASSERT_GE(prediction.head, 0);
  auto predicted_head = prediction.joints.select(1, prediction.head).to(at::kDouble);
  EXPECT_LT((predicted_head - head).abs().max().item<double>(), 1e-4);
}

}  // namespace

// A model with output smoothing: sage infer and sage eval run it unless --no-smoothing, and the
// eval's settings say which.
TEST_F(EvalCli, SmoothingRunsAsTheModelSaysUnlessTurnedOff) {
  auto config = sage::engine::parse_model_config(kTinyModel, "tiny");
  config.smoothing.joint_weights.assign(22, 0.3);
  config.smoothing.joint_weights[20] = config.smoothing.joint_weights[21] = 1.0;
  torch::manual_seed(3);
  sage::model::SageModel model(config);
  const std::string smooth_model = dir.file("smooth.sage");
  sage::io::save_model_file(smooth_model, sage::model::model_file_of(*model));

  const std::string common = " --model " + smooth_model + " --init-noise-sigma 0";
  auto infer = [&](const std::string& flags, const std::string& out) {
    auto r = run_command(sage_binary() + " -q infer" + common + " --input " + data_dir +
                         "/A/seq0.npz --output " + out + " --no-ik" + flags);
    EXPECT_EQ(r.exit_code, 0) << r.out;
    return sage::io::read_npy(out).tensor.view({-1, 22, 6});
  };
  const at::Tensor smoothed = infer("", dir.file("on.npy")),
                   raw = infer(" --no-smoothing", dir.file("off.npy"));
  EXPECT_TRUE(at::equal(smoothed.narrow(1, 20, 2), raw.narrow(1, 20, 2)));  // weight 1: as predicted
  EXPECT_GT((smoothed.select(1, 0) - raw.select(1, 0)).abs().max().item<double>(), 1e-3);
  EXPECT_TRUE(at::equal(smoothed[0], raw[0]));  // the first frame starts the low-pass

  auto report = [&](const std::string& flags, const std::string& name) {
    auto r = run_command(sage_binary() + " -q eval" + common + " --data " + data_dir + " --json " +
                         dir.file(name) + flags);
    EXPECT_EQ(r.exit_code, 0) << r.out;
    return nlohmann::json::parse(sage::test::read_bytes(dir.file(name)));
  };
  const auto on = report("", "on.json"), off = report(" --no-smoothing", "off.json");
  EXPECT_EQ(on["settings"]["smoothing"], true);
  EXPECT_EQ(off["settings"]["smoothing"], false);
  // Each report's seq0 is the motion infer wrote with the same setting (sage metrics on it).
  for (const auto& [eval, npy] : {std::pair{&on, "on.npy"}, std::pair{&off, "off.npy"}}) {
    auto r = run_command(sage_binary() + " -q metrics --data " + data_dir + "/A/seq0.npz --prediction " +
                         dir.file(npy) + " --json " + dir.file("m.json"));
    ASSERT_EQ(r.exit_code, 0) << r.out;
    const auto metrics = nlohmann::json::parse(sage::test::read_bytes(dir.file("m.json")))["summary"];
    const auto& sequences = (*eval)["sequences"];
    auto seq0 = std::find_if(sequences.begin(), sequences.end(),
                             [](const nlohmann::json& s) { return s["path"] == "A/seq0.npz"; });
    ASSERT_NE(seq0, sequences.end());
    for (const char* key : {"mpjpe", "mpjre", "pred_jitter"})
      EXPECT_NEAR((*seq0)[key].get<double>(), metrics[key].get<double>(), 1e-3) << npy << " " << key;
  }
  EXPECT_NE(on["summary"]["mpjre"].get<double>(), off["summary"]["mpjre"].get<double>());
}
