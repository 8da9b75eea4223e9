#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "data/features.h"
#include "data/sequence.h"
#include "eval/evaluate.h"
#include "eval_fixtures.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "io/recording.h"
#include "sage/error.h"
#include "test_util.h"

namespace sage::eval {
namespace {

using sage::test::TempDir;

data::PreparedSequence make_sequence(int64_t T, int64_t seed) {
  auto skeleton = sage::test::smpl_like_skeleton();
  auto R = geo::axis_angle_to_matrix(sage::test::smooth_axis_angles(T + 1, 0.5, seed));
  auto t = at::arange(T + 1, at::kDouble).view({T + 1, 1}) / 60.0;
  auto trans = at::cat({0.5 * t, 0.2 * t, 0.0 * t}, 1);
  return data::build_sequence(R, trans, skeleton, 60.0, true);
}

// Writes sequences under dir with a manifest; returns the ground-truth 6D per relative path.
std::map<std::string, at::Tensor> write_dataset(const std::string& dir, bool manifest = true) {
  struct Entry {
    std::string path, split;
    int64_t frames, seed;
  };
  const std::vector<Entry> entries = {{"A/one.npz", "test", 30, 1},
                                      {"A/two.npz", "train", 40, 2},
                                      {"B/three.npz", "test", 50, 3},
                                      {"B/four.npz", "test", 25, 4}};
  std::map<std::string, at::Tensor> truth;
  nlohmann::json list = nlohmann::json::array();
  for (const auto& e : entries) {
    auto seq = make_sequence(e.frames, e.seed);
    data::write_sequence(dir + "/" + e.path, seq);
    truth[e.path] = seq.rotation_local;
    list.push_back({{"path", e.path}, {"split", e.split}, {"frames", e.frames}});
  }
  if (manifest) std::ofstream(dir + "/manifest.json") << nlohmann::json{{"sequences", list}}.dump();
  return truth;
}

// A predictor that answers the ground truth of each sequence (recognised by its sparse input),
// with joint 5 turned by `extra_deg` about x.
Predictor oracle(const std::string& dir, const std::map<std::string, at::Tensor>& truth,
                 double extra_deg = 0) {
  std::vector<std::pair<at::Tensor, at::Tensor>> table;
  for (const auto& [path, rot] : truth) table.emplace_back(data::read_sequence(dir + "/" + path).sparse, rot);
  return [table, extra_deg](const at::Tensor& sparse) {
    for (const auto& [s, rot] : table)
      if (s.sizes() == sparse.sizes() && at::equal(s, sparse)) {
        const int64_t T = rot.size(0);
        auto R = geo::sixd_to_matrix(rot.to(at::kDouble).view({T, 22, 6}));
        auto turn = geo::axis_angle_to_matrix(at::tensor({extra_deg * M_PI / 180, 0.0, 0.0}, at::kDouble));
        R.select(1, 5).copy_(at::matmul(R.select(1, 5), turn));
        return geo::matrix_to_6d(R).reshape({T, 132}).to(at::kFloat);
      }
    throw std::runtime_error("unknown sequence");
  };
}

EvalOptions quiet_options(const std::string& split = "test") {
  EvalOptions options;
  options.split = split;
  options.progress = false;
  return options;
}

TEST(Evaluate, PerfectPredictionScoresZeroAndJitterMatchesGroundTruth) {
  TempDir dir;
  auto truth = write_dataset(dir.path());
  auto report = evaluate_dataset(dir.path(), oracle(dir.path(), truth), quiet_options());
  ASSERT_EQ(report.sequences.size(), 3u);  // the test split only
  EXPECT_EQ(report.frames, 30 + 50 + 25);
  EXPECT_LT(report.mean.mpjre, 1e-3);
  EXPECT_LT(report.mean.mpjpe, 1e-3);
  EXPECT_LT(report.mean.mpjve, 1e-2);
  EXPECT_GT(report.mean.gt_jitter, 0);
  EXPECT_NEAR(report.mean.pred_jitter, report.mean.gt_jitter, 1e-2 * report.mean.gt_jitter);
  EXPECT_TRUE(report.notes.empty());
}

TEST(Evaluate, KnownJointErrorAndPerSourceBreakdown) {
  TempDir dir;
  auto truth = write_dataset(dir.path());
  auto report = evaluate_dataset(dir.path(), oracle(dir.path(), truth, 12.0), quiet_options());
  // the knee turned about its own x: a rotation error, and the lower leg moves
  EXPECT_GT(report.mean.lowerpe, 0.1);
  EXPECT_LT(report.mean.handpe, 1e-3);  // the head placement keeps the upper body exact
  ASSERT_EQ(report.by_source.size(), 2u);
  EXPECT_EQ(report.by_source[0].source, "A");
  EXPECT_EQ(report.by_source[0].sequences, 1);
  EXPECT_EQ(report.by_source[1].source, "B");
  EXPECT_EQ(report.by_source[1].sequences, 2);
  EXPECT_EQ(report.by_source[1].frames, 75);
  // the summary is the mean over sequences, and each source's over its own
  double sum = 0;
  for (const auto& s : report.sequences) sum += s.metrics.mpjre;
  EXPECT_NEAR(report.mean.mpjre, sum / 3, 1e-12);
  EXPECT_NEAR(report.by_source[1].mean.mpjre,
              (report.sequences[1].metrics.mpjre + report.sequences[2].metrics.mpjre) / 2, 1e-12);
  auto table = format_report_table(report);
  EXPECT_NE(table.find("mpjre (deg)"), std::string::npos) << table;
  EXPECT_NE(table.find("gt_jitter (m/s^3)"), std::string::npos) << table;
}

TEST(Evaluate, FallsBackToAllSequences) {
  TempDir dir;
  auto truth = write_dataset(dir.path());
  auto report = evaluate_dataset(dir.path(), oracle(dir.path(), truth), quiet_options("validation"));
  EXPECT_EQ(report.sequences.size(), 4u);
  ASSERT_EQ(report.notes.size(), 1u);
  EXPECT_NE(report.notes[0].find("no sequence in split 'validation'"), std::string::npos);

  TempDir bare;
  auto truth2 = write_dataset(bare.path(), false);
  auto report2 = evaluate_dataset(bare.path(), oracle(bare.path(), truth2), quiet_options());
  EXPECT_EQ(report2.sequences.size(), 4u);
}

TEST(Evaluate, WrongFrameCountNamesTheSequence) {
  TempDir dir;
  write_dataset(dir.path());
  Predictor short_by_one = [](const at::Tensor& sparse) { return at::zeros({sparse.size(0) - 1, 132}); };
  try {
    evaluate_dataset(dir.path(), short_by_one, quiet_options());
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("A/one.npz: prediction has 29 frames but the sequence has 30"),
              std::string::npos)
        << e.what();
  }
}

TEST(Evaluate, JsonReportHasEveryMetric) {
  TempDir dir;
  auto truth = write_dataset(dir.path());
  auto report = evaluate_dataset(dir.path(), oracle(dir.path(), truth, 5.0), quiet_options());
  report.settings["model"] = "m.sage";
  auto path = dir.file("out/report.json");
  write_report_json(path, report);
  auto j = nlohmann::json::parse(sage::test::read_bytes(path));
  for (const char* key : {"mpjre",          "upperre",          "lowerre",        "mpjpe",
                          "mpjve",          "handpe",           "upperpe",        "lowerpe",
                          "rootpe",         "pred_jitter",      "gt_jitter",      "pred_foot_skate",
                          "gt_foot_skate",  "pred_contact",     "gt_contact",     "contact_precision",
                          "contact_recall", "pred_penetration", "gt_penetration", "pred_float_bob",
                          "gt_float_bob",   "pred_foot_height", "gt_foot_height"}) {
    EXPECT_TRUE(j["summary"].contains(key)) << key;
    EXPECT_TRUE(j["sequences"][0].contains(key)) << key;
    EXPECT_TRUE(j["by_source"]["B"].contains(key)) << key;
  }
  EXPECT_DOUBLE_EQ(j["summary"]["mpjre"].get<double>(), report.mean.mpjre);
  EXPECT_EQ(j["summary"]["sequences"].get<int>(), 3);
  EXPECT_EQ(j["settings"]["model"], "m.sage");
  EXPECT_EQ(j["units"]["mpjve"], "cm/s");
  EXPECT_EQ(j["units"]["pred_foot_skate"], "cm/s");
  EXPECT_EQ(j["units"]["contact_precision"], "fraction");
  EXPECT_EQ(j["units"]["pred_float_bob"], "cm");
  EXPECT_FALSE(j.contains("by_group"));  // no grouping asked for
  EXPECT_FALSE(j["sequences"][0].contains("group"));
  EXPECT_EQ(j["sequences"][1]["path"], "B/four.npz");
}

TEST(Evaluate, GroupByPutsEachKindOfMotionInItsGroup) {
  TempDir dir;
  const std::vector<std::pair<std::string, int64_t>> entries = {{"bn/dataset-1_walk_happy_001.npz", 30},
                                                                {"bn/dataset-1_walk_sad_001.npz", 20},
                                                                {"bn/dataset-2_run-fast_proud_001.npz", 40},
                                                                {"bn/odd.npz", 25}};
  std::map<std::string, at::Tensor> truth;
  int64_t seed = 1;
  for (const auto& [path, frames] : entries) {
    auto seq = make_sequence(frames, seed++);
    data::write_sequence(dir.path() + "/" + path, seq);
    truth[path] = seq.rotation_local;
  }
  auto options = quiet_options();
  options.group_by = "dataset-\\d+_([a-z-]+)_";
  auto report = evaluate_dataset(dir.path(), oracle(dir.path(), truth, 8.0), options);
  ASSERT_EQ(report.by_group.size(), 3u);  // sorted by name
  EXPECT_EQ(report.by_group[0].source, "other");
  EXPECT_EQ(report.by_group[0].sequences, 1);
  EXPECT_EQ(report.by_group[1].source, "run-fast");
  EXPECT_EQ(report.by_group[1].frames, 40);
  EXPECT_EQ(report.by_group[2].source, "walk");
  EXPECT_EQ(report.by_group[2].sequences, 2);
  EXPECT_EQ(report.by_group[2].frames, 50);
  ASSERT_EQ(report.by_source.size(), 1u);  // one folder
  // each group's mean is over its own sequences (sorted paths: walk_happy, walk_sad come first)
  EXPECT_NEAR(report.by_group[2].mean.mpjpe,
              (report.sequences[0].metrics.mpjpe + report.sequences[1].metrics.mpjpe) / 2, 1e-12);
  EXPECT_EQ(report.sequences[2].group, "run-fast");
  EXPECT_EQ(report.sequences[3].group, "other");
  auto table = format_group_table(report);
  EXPECT_NE(table.find("run-fast"), std::string::npos) << table;
  EXPECT_NE(table.find("contact_p"), std::string::npos) << table;
  auto j = report_to_json(report);
  EXPECT_EQ(j["group_by"], options.group_by);
  EXPECT_EQ(j["by_group"]["walk"]["sequences"], 2);
  EXPECT_DOUBLE_EQ(j["by_group"]["walk"]["gt_foot_skate"].get<double>(),
                   report.by_group[2].mean.gt_foot_skate);
  EXPECT_EQ(j["sequences"][0]["group"], "walk");
  EXPECT_TRUE(
      format_group_table(evaluate_dataset(dir.path(), oracle(dir.path(), truth), quiet_options())).empty());

  options.group_by = "([a-z";
  EXPECT_THROW(evaluate_dataset(dir.path(), oracle(dir.path(), truth), options), sage::Error);
}

TEST(Evaluate, GroupIsTheFirstCaptureOrTheWholeMatch) {
  EXPECT_EQ(group_of("x/dataset-1_bow_active_001.npz", group_pattern("dataset-\\d+_([a-z-]+)_", "t")), "bow");
  EXPECT_EQ(group_of("x/dataset-1_bow_active_001.npz", group_pattern("bow|walk", "t")), "bow");
  EXPECT_EQ(group_of("CMU/01_01.npz", group_pattern("dataset-\\d+_([a-z-]+)_", "t")), "other");
  EXPECT_EQ(group_of("a.npz", group_pattern("(b)?a", "t")), "other");  // an empty group
  try {
    group_pattern("(", "--group-by");
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("--group-by"), std::string::npos) << e.what();
  }
}

TEST(Evaluate, AxisAnglePredictionsAreAccepted) {
  auto seq = make_sequence(12, 7);
  auto aa = at::cat({seq.root_orient, seq.pose_body}, 1);  // (T,66)
  auto R = prediction_to_rotations(aa, 12, "p.npy");
  auto m = evaluate_sequence(seq, R, "s");
  EXPECT_LT(m.mpjre, 1e-3);
  EXPECT_LT(m.mpjpe, 1e-3);
  EXPECT_THROW(prediction_to_rotations(aa, 13, "p.npy"), sage::Error);
  EXPECT_THROW(prediction_to_rotations(at::zeros({12, 70}), 12, "p.npy"), sage::Error);
}

TEST(Evaluate, SourceIsTheFirstFolderOrTheDatasetName) {
  EXPECT_EQ(source_of("CMU/01/01_01.npz", "data"), "CMU");
  EXPECT_EQ(source_of("walk.npz", "bandai"), "bandai");
}

TEST(Evaluate, RecordingOfTheObservedJointsGivesTheTrainingFeatures) {
  // The controller stands for the wrist joint: a recording of the head's and wrists' global
  // transforms (AMASS frame) must give the very features dataset preparation computes.
  TempDir dir;
  const int64_t T = 30;
  auto skeleton = sage::test::smpl_like_skeleton();
  auto R = geo::axis_angle_to_matrix(sage::test::smooth_axis_angles(T + 1, 0.5, 9));
  auto trans = at::zeros({T + 1, 3}, at::kDouble);
  auto seq = data::build_sequence(R, trans, skeleton, 60.0, true);
  auto fk = geo::forward_kinematics(skeleton, R.narrow(0, 1, T), trans.narrow(0, 1, T));
  auto observed = at::tensor({15, 20, 21}, at::kLong);
  auto path = dir.file("rec.csv");
  io::write_recording_csv(path, fk.global_rotations.index_select(1, observed),
                          fk.positions.index_select(1, observed), 60);
  auto rec = io::read_recording(path);
  auto sparse = data::sparse_features(rec.rotations, rec.positions);
  // frame 0 of a recording has no predecessor; every later frame matches
  EXPECT_TRUE(
      at::allclose(sparse.narrow(0, 1, T - 1).to(at::kFloat), seq.sparse.narrow(0, 1, T - 1), 1e-5, 1e-5));
}

}  // namespace
}  // namespace sage::eval
