// `prepare amass` on generated AMASS-format motions and a generated SMPL-H-shaped body model,
// every output key checked by an independent numpy computation.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "data/prepare.h"
#include "data_test_util.h"
#include "reference_numpy.h"

namespace {

using namespace sage;

// Writes DIR/smplh/male/model.npz (40 vertices, 52 joints, SMPL-H kintree with the uint32 root
// marker) and an AMASS tree: CMU/s1/walk_poses.npz (120 fps, random poses, non-zero betas that
// must be ignored), HumanEva/s2/turn_poses.npz (60 fps, 'mocap_frame_rate', only the left
// elbow turning at 0.1 rad per frame, constant translation), CMU/s1/shape.npz and
// Other/notes.npz (no motion).
const char* kGenerate = R"PY(
import os, sys
import numpy as np
d = sys.argv[1]
rng = np.random.default_rng(0)
V = 40
parents = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
for base, wrist in ((22, 20), (37, 21)):
    for f in range(5):
        for k in range(3):
            parents.append(wrist if k == 0 else base + 3 * f + k - 1)
kin = np.array([parents, list(range(52))], dtype=np.int64)
kin[0, 0] = 4294967295
Jreg = rng.random((52, V)); Jreg /= Jreg.sum(1, keepdims=True)
os.makedirs(d + '/smplh/male')
np.savez(d + '/smplh/male/model.npz', v_template=rng.normal(size=(V, 3)) * 0.3,
         shapedirs=rng.normal(size=(V, 3, 16)) * 0.05, J_regressor=Jreg, kintree_table=kin,
         posedirs=np.zeros((V, 3, 459)), weights=np.full((V, 52), 1 / 52),
         f=np.zeros((8, 3), np.uint32))
for sub in ('amass/CMU/s1', 'amass/HumanEva/s2', 'amass/Other'):
    os.makedirs(d + '/' + sub)
T = 11
trans = np.cumsum(rng.normal(size=(T, 3)) * 0.02, axis=0) + [0.1, 0.2, 0.9]
np.savez(d + '/amass/CMU/s1/walk_poses.npz', poses=rng.normal(size=(T, 156)) * 0.5, trans=trans,
         betas=rng.normal(size=16), gender=np.array('female'), mocap_framerate=np.array(120.0),
         dmpls=np.zeros((T, 8)))
T = 9
poses = np.zeros((T, 156)); poses[:, 0] = 0.7
poses[:, 18 * 3 + 2] = 0.1 * np.arange(T)
np.savez(d + '/amass/HumanEva/s2/turn_poses.npz', poses=poses, trans=np.tile([0.5, -0.2, 0.9], (T, 1)),
         betas=np.zeros(16), gender=np.array('male'), mocap_frame_rate=np.array(60.0))
np.savez(d + '/amass/CMU/s1/shape.npz', betas=np.zeros(16), gender=np.array('male'))
np.savez(d + '/amass/Other/notes.npz', foo=np.zeros(3))
)PY";

const char* kCheck = R"PY(
d, out = sys.argv[1], sys.argv[2]
m = np.load(d + '/smplh/male/model.npz')
J = (m['J_regressor'] @ m['v_template'])[:22]        # zero shape, male model
offsets = J.copy(); offsets[1:] = J[1:] - J[PARENTS[1:]]
for name, stride, fps in (('CMU/s1/walk_poses', 2, 120.0), ('HumanEva/s2/turn_poses', 1, 60.0)):
    a = np.load(d + '/amass/' + name + '.npz')
    poses, trans = a['poses'][::stride], a['trans'][::stride]
    local = rodrigues(poses[:, :66].reshape(-1, 22, 3))
    z = check_sequence(out + '/' + name + '.npz', local, trans, offsets, fps / stride)
    if name.startswith('HumanEva'):
        # Hand-built: left elbow 6D at kept frame k is Rz(0.1 (k+1)); the left wrist turns by
        # Rz(0.1) each frame; the root never moves, so the head's dp is zero.
        k = np.arange(1, len(poses))
        c, s = np.cos(0.1 * k), np.sin(0.1 * k)
        e = np.stack([c, s, 0 * k, -s, c, 0 * k], 1)
        close('elbow 6D', z['rotation_local'][:, 18 * 6:19 * 6], e)
        close('wrist drot', z['sparse'][:, 24:30], np.tile([np.cos(.1), np.sin(.1), 0, -np.sin(.1), np.cos(.1), 0], (len(k), 1)))
        close('head dp', z['sparse'][:, 45:48], np.zeros((len(k), 3)))
        close('trans', z['trans'], np.tile([0.5, -0.2, 0.9], (len(k), 1)))
man = json.load(open(out + '/' + sys.argv[3]))
frames = {s['path']: s['frames'] for s in man['sequences']}
want = {'CMU/s1/walk_poses.npz': 5, 'HumanEva/s2/turn_poses.npz': 8}  # 11 at 120 -> 6 -> 5; 9 -> 8
if frames != want: sys.exit('manifest frames %s, expected %s' % (frames, want))
if man['totals']['frames'] != 13: sys.exit('manifest total frames %s' % man['totals']['frames'])
print('ok')
)PY";

class PrepareAmass : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!test::have_numpy()) GTEST_SKIP() << "/usr/bin/python3 with numpy is not available";
    auto gen = test::run_python(dir / "gen.py", kGenerate, dir.path());
    ASSERT_EQ(gen.status, 0) << gen.output;
    options.body_model = dir / "smplh/male/model.npz";
    options.root = dir / "amass";
    common.out_dir = dir / "out";
    common.quiet = true;
    common.threads = 2;
  }
  test::ScriptResult check(const std::string& manifest = "manifest.json") {
    return test::run_python(dir / "check.py", std::string(test::kNumpyReference) + kCheck,
                            dir.path() + " " + common.out_dir + " " + manifest);
  }
  test::ScratchDir dir;
  data::AmassOptions options;
  data::PrepareCommon common;
};

TEST_F(PrepareAmass, EveryKeyMatchesNumpyReference) {
  auto report = data::prepare_amass(options, common);
  EXPECT_EQ(report.sequences, 2);
  EXPECT_EQ(report.written, 2);
  EXPECT_EQ(report.frames, 13);
  ASSERT_EQ(report.skipped, 2) << report.summary();
  std::string reasons;
  for (const auto& f : report.files)
    if (f.status == "skipped") reasons += f.source + ": " + f.reason + "\n";
  EXPECT_NE(reasons.find("shape.npz: body shape file"), std::string::npos) << reasons;
  EXPECT_NE(reasons.find("notes.npz"), std::string::npos) << reasons;
  auto result = check();
  EXPECT_EQ(result.status, 0) << result.output;
}

nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

std::map<std::string, std::string> splits_of(const nlohmann::json& manifest) {
  std::map<std::string, std::string> out;
  for (const auto& s : manifest["sequences"]) out[s["path"]] = s["split"];
  return out;
}

TEST_F(PrepareAmass, Protocol1ListsGiveSplitsAndReportMissingFiles) {
  test::write_text(dir / "splits/CMU_train.txt", "CMU/s1/walk_poses.npz\n");
  test::write_text(dir / "splits/CMU_test.txt", "HumanEva/s2/turn_poses.npz\r\n\nCMU/s9/missing_poses.npz\n");
  options.splits_dir = dir / "splits";
  options.protocol = 1;
  common.split.val_fraction = 0;
  auto report = data::prepare_amass(options, common);
  EXPECT_EQ(report.sequences, 2);
  ASSERT_EQ(report.skipped, 1) << report.summary();
  EXPECT_NE(report.files.back().reason.find("CMU_test.txt line 3"), std::string::npos)
      << report.files.back().reason;
  auto splits = splits_of(read_json(common.out_dir + "/manifest.json"));
  EXPECT_EQ(splits["CMU/s1/walk_poses.npz"], "train");
  EXPECT_EQ(splits["HumanEva/s2/turn_poses.npz"], "test");
}

TEST_F(PrepareAmass, Protocol2SplitsByDataset) {
  options.protocol = 2;
  common.split.val_fraction = 0;
  auto report = data::prepare_amass(options, common);
  EXPECT_EQ(report.sequences, 2);
  EXPECT_EQ(report.excluded, 1);  // Other/notes.npz
  auto splits = splits_of(read_json(common.out_dir + "/manifest.json"));
  EXPECT_EQ(splits["CMU/s1/walk_poses.npz"], "train");
  EXPECT_EQ(splits["HumanEva/s2/turn_poses.npz"], "test");
}

TEST_F(PrepareAmass, MissingBodyModelFailsClearly) {
  options.body_model = dir / "nope/model.npz";
  try {
    data::prepare_amass(options, common);
    FAIL() << "expected an error";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("nope/model.npz"), std::string::npos) << e.what();
  }
}

}  // namespace
