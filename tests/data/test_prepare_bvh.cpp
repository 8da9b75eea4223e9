// `prepare bvh` on generated BVH files (Bandai-Namco, CMU and Mixamo namings, cm / CMU units /
// metres, 30 / 120 / 50 fps), checked against an independent numpy retargeting.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <nlohmann/json.hpp>

#include "data/bvh_retarget.h"
#include "data/prepare.h"
#include "data_test_util.h"
#include "io/bvh.h"
#include "reference_numpy.h"
#include "sage/error.h"

namespace {

using namespace sage;
namespace fs = std::filesystem;

// Generates DIR/bvh/{bandai/dataset-2_walk_normal_001.bvh.gz, bandai/spin.bvh, cmu/131_like.bvh,
// mixamo/m.bvh, bad.bvh} and DIR/robot/{robot.bvh, map.json}; `check DIR OUT` compares the
// prepared outputs with its own mapping, resampling (geodesic interpolation) and FK.
const char* kBvhScript = R"PY(
import gzip
A = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])   # y-up -> z-up

def euler(order, deg):
    R = np.tile(np.eye(3), (deg.shape[0], 1, 1))
    for i, ax in enumerate(order):
        R = R @ np.stack([rot_axis(ax, a) for a in deg[:, i]])
    return R

class Source:
    def __init__(self, joints, order, six, fps, T, seed):
        self.names = [j[0] for j in joints]
        self.parents = [self.names.index(j[1]) if j[1] else -1 for j in joints]
        self.offsets = np.array([j[2] for j in joints], dtype=float)
        self.order, self.six, self.fps, self.T = order, six, fps, T
        self.rot = np.zeros((T, len(joints), 3))
        self.pos = np.tile(self.offsets, (T, 1, 1))
        self.rng = np.random.default_rng(seed)
    def globals(self):
        J = len(self.names)
        G = np.zeros((self.T, J, 3, 3)); P = np.zeros((self.T, J, 3))
        for j, p in enumerate(self.parents):
            L = euler(self.order, self.rot[:, j])
            if p < 0:
                G[:, j] = L; P[:, j] = self.pos[:, j]
            else:
                G[:, j] = G[:, p] @ L
                P[:, j] = P[:, p] + np.einsum('tab,tb->ta', G[:, p], self.pos[:, j])
        return G, P
    def rest(self):
        R = np.zeros_like(self.offsets)
        for j, p in enumerate(self.parents):
            R[j] = self.offsets[j] + (R[p] if p >= 0 else 0)
        return R
    def text(self):
        out = ['HIERARCHY']
        kids = {i: [c for c, p in enumerate(self.parents) if p == i] for i in range(len(self.names))}
        chans = []
        def emit(j, depth):
            ind = '\t' * depth
            out.append('%s%s %s' % (ind, 'ROOT' if self.parents[j] < 0 else 'JOINT', self.names[j]))
            out.append(ind + '{')
            out.append('%s\tOFFSET %.6f %.6f %.6f' % ((ind,) + tuple(self.offsets[j])))
            c = [a + 'rotation' for a in self.order]
            if self.parents[j] < 0 or self.six: c = ['Xposition', 'Yposition', 'Zposition'] + c
            chans.append((j, len(c) == 6))
            out.append('%s\tCHANNELS %d %s' % (ind, len(c), ' '.join(c)))
            if not kids[j]:
                out.extend([ind + '\tEnd Site', ind + '\t{', ind + '\t\tOFFSET 0.0 1.0 0.0', ind + '\t}'])
            for k in kids[j]: emit(k, depth + 1)
            out.append(ind + '}')
        emit(0, 0)
        assert [c[0] for c in chans] == list(range(len(self.names))), 'joints not in DFS order'
        out += ['MOTION', 'Frames: %d' % self.T, 'Frame Time: %.7f' % (1.0 / self.fps)]
        for t in range(self.T):
            row = []
            for j, six in chans:
                if six: row += list(self.pos[t, j])
                row += list(self.rot[t, j])
            out.append(' '.join('%.6f' % v for v in row))
        return '\n'.join(out) + '\n'

def bandai_joints(prefix=''):
    J = [('joint_Root', None, (0, 0, 0)), ('Hips', 'joint_Root', (0, 90, 0)),
         ('Spine', 'Hips', (0, 15, 0)), ('Chest', 'Spine', (0, 10, 0)), ('Neck', 'Chest', (0, 15, 0)),
         ('Head', 'Neck', (0, 8, 0))]
    for side, sx in (('L', 1), ('R', -1)):
        J += [('Shoulder_' + side, 'Chest', (4 * sx, 12, 0)), ('UpperArm_' + side, 'Shoulder_' + side, (12 * sx, 0, 0)),
              ('LowerArm_' + side, 'UpperArm_' + side, (25 * sx, 0, 0)), ('Hand_' + side, 'LowerArm_' + side, (22 * sx, 0, 0))]
    for side, sx in (('L', 1), ('R', -1)):
        J += [('UpperLeg_' + side, 'Hips', (9 * sx, -5, 0)), ('LowerLeg_' + side, 'UpperLeg_' + side, (0, -40, 0)),
              ('Foot_' + side, 'LowerLeg_' + side, (0, -40, 0)), ('Toes_' + side, 'Foot_' + side, (0, -5, 12))]
    return [(prefix + n, prefix + p if p else None, o) for n, p, o in J]

CMU = [('Hips', None, (0, 0, 0)),
       ('LHipJoint', 'Hips', (0, 0, 0)), ('LeftHip', 'LHipJoint', (1.24777, -1.64261, 0.71711)),
       ('LeftKnee', 'LeftHip', (2.49329, -6.85026, 0)), ('LeftAnkle', 'LeftKnee', (2.3677, -6.5052, 0)),
       ('LeftToe', 'LeftAnkle', (0.1482, -0.40718, 2.21395)),
       ('RHipJoint', 'Hips', (0, 0, 0)), ('RightHip', 'RHipJoint', (-1.1832, -1.64261, 0.71711)),
       ('RightKnee', 'RightHip', (-2.46559, -6.77417, 0)), ('RightAnkle', 'RightKnee', (-2.3845, -6.55136, 0)),
       ('RightToe', 'RightAnkle', (-0.17454, -0.47954, 2.02925)),
       ('lowerback', 'Hips', (0, 0, 0)), ('Chest', 'lowerback', (-0.02305, 1.9866, 0.00319)),
       ('Chest2', 'Chest', (-0.00718, 1.99033, -0.00533)), ('lowerneck', 'Chest2', (0, 0, 0)),
       ('Neck', 'lowerneck', (0.00095, 1.61015, 0.10698)), ('Head', 'Neck', (-0.0106, 1.59924, 0.01317)),
       ('LeftCollar', 'Chest2', (0, 0, 0)), ('LeftShoulder', 'LeftCollar', (3.05381, 1.47088, -0.01697)),
       ('LeftElbow', 'LeftShoulder', (0, -4.25106, 0)), ('LeftWrist', 'LeftElbow', (0, -3.27592, 0)),
       ('lhand', 'LeftWrist', (0, 0, 0)), ('LFingers', 'lhand', (0, -0.65781, 0)),
       ('RightCollar', 'Chest2', (0, 0, 0)), ('RightShoulder', 'RightCollar', (-2.83695, 1.31619, -0.22674)),
       ('RightElbow', 'RightShoulder', (0, -4.46073, 0)), ('RightWrist', 'RightElbow', (0, -3.44416, 0))]

MIXAMO = [('Hips', None, (0, 1.0, 0)), ('Spine', 'Hips', (0, 0.1, 0)), ('Spine1', 'Spine', (0, 0.12, 0)),
          ('Spine2', 'Spine1', (0, 0.12, 0)), ('Neck', 'Spine2', (0, 0.15, 0)), ('Head', 'Neck', (0, 0.1, 0))]
for side, sx in (('Left', 1), ('Right', -1)):
    MIXAMO += [(side + 'Shoulder', 'Spine2', (0.05 * sx, 0.12, 0)), (side + 'Arm', side + 'Shoulder', (0.12 * sx, 0, 0)),
               (side + 'ForeArm', side + 'Arm', (0.26 * sx, 0, 0)), (side + 'Hand', side + 'ForeArm', (0.24 * sx, 0, 0))]
for side, sx in (('Left', 1), ('Right', -1)):
    MIXAMO += [(side + 'UpLeg', 'Hips', (0.09 * sx, -0.06, 0)), (side + 'Leg', side + 'UpLeg', (0, -0.44, 0)),
               (side + 'Foot', side + 'Leg', (0, -0.42, 0)), (side + 'ToeBase', side + 'Foot', (0, -0.05, 0.13))]
MIXAMO = [('mixamorig:' + n, 'mixamorig:' + p if p else None, o) for n, p, o in MIXAMO]

SMPL_NAMES = ['pelvis', 'l_hip', 'r_hip', 'spine1', 'l_knee', 'r_knee', 'spine2', 'l_ankle', 'r_ankle',
              'spine3', 'l_foot', 'r_foot', 'neck', 'l_collar', 'r_collar', 'head', 'l_shoulder',
              'r_shoulder', 'l_elbow', 'r_elbow', 'l_wrist', 'r_wrist']
MAPS = {
  'bandai': ['Hips', 'UpperLeg_L', 'UpperLeg_R', 'Spine', 'LowerLeg_L', 'LowerLeg_R', None, 'Foot_L', 'Foot_R',
             'Chest', 'Toes_L', 'Toes_R', 'Neck', 'Shoulder_L', 'Shoulder_R', 'Head', 'UpperArm_L', 'UpperArm_R',
             'LowerArm_L', 'LowerArm_R', 'Hand_L', 'Hand_R'],
  'cmu': ['Hips', 'LeftHip', 'RightHip', 'lowerback', 'LeftKnee', 'RightKnee', 'Chest', 'LeftAnkle', 'RightAnkle',
          'Chest2', 'LeftToe', 'RightToe', 'lowerneck', 'LeftCollar', 'RightCollar', 'Head', 'LeftShoulder',
          'RightShoulder', 'LeftElbow', 'RightElbow', 'LeftWrist', 'RightWrist'],
  'mixamo': ['mixamorig:' + n for n in ['Hips', 'LeftUpLeg', 'RightUpLeg', 'Spine', 'LeftLeg', 'RightLeg', 'Spine1',
             'LeftFoot', 'RightFoot', 'Spine2', 'LeftToeBase', 'RightToeBase', 'Neck', 'LeftShoulder',
             'RightShoulder', 'Head', 'LeftArm', 'RightArm', 'LeftForeArm', 'RightForeArm', 'LeftHand', 'RightHand']],
}
MAPS['robot'] = ['x_' + n if n else None for n in MAPS['bandai']]

def make_sources():
    S = {}
    s = Source(bandai_joints(), 'ZXY', True, 30, 6, 1)
    s.rot = s.rng.normal(size=s.rot.shape) * 25
    s.pos[:, 0] = s.rng.normal(size=(s.T, 3)) * 3          # joint_Root moves and turns: folded
    s.pos[:, 1] = [0, 90, 0] + np.cumsum(s.rng.normal(size=(s.T, 3)) * 2, 0)
    S['bandai/dataset-2_walk_normal_001.bvh.gz'] = (s, 'bandai', 0.01)
    s = Source(bandai_joints(), 'ZXY', True, 30, 5, 2)      # only the left elbow turns, 20 deg/frame
    s.rot[:, s.names.index('LowerArm_L'), 0] = 20 * np.arange(s.T)
    S['bandai/spin.bvh'] = (s, 'bandai', 0.01)
    s = Source(CMU, 'ZYX', False, 120, 9, 3)                # only LHipJoint turns, 10 deg/frame
    s.rot[:, s.names.index('LHipJoint'), 0] = 10 * np.arange(s.T)
    S['cmu/131_like.bvh'] = (s, 'cmu', 0.056444)
    s = Source(MIXAMO, 'ZYX', False, 50, 6, 4)
    s.rot = s.rng.normal(size=s.rot.shape) * 20
    s.pos[:, 0] += np.cumsum(s.rng.normal(size=(s.T, 3)) * 0.02, 0)
    S['mixamo/m.bvh'] = (s, 'mixamo', 1.0)
    s = Source(bandai_joints('x_'), 'ZXY', True, 60, 4, 5)
    s.rot = s.rng.normal(size=s.rot.shape) * 25
    S['robot.bvh'] = (s, 'robot', 0.01)
    return S

def log_rot(R):
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    if angle < 1e-12: return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2 * np.sin(angle)) * angle

def retarget(s, mapping, scale):
    G, P = s.globals()
    rest = s.rest()
    Gm, Rm, idx = [None] * 22, [None] * 22, [None] * 22
    for j in range(22):
        p = PARENTS[j]
        if mapping[j] is None:
            Gm[j], Rm[j] = Gm[p], Rm[p]
        else:
            idx[j] = s.names.index(mapping[j])
            Gm[j], Rm[j] = A @ G[:, idx[j]], rest[idx[j]]
    L = np.stack([Gm[j] if PARENTS[j] < 0 else np.swapaxes(Gm[PARENTS[j]], -1, -2) @ Gm[j] for j in range(22)], 1)
    off = np.stack([np.zeros(3) if PARENTS[j] < 0 else scale * (Rm[j] - Rm[PARENTS[j]]) for j in range(22)])
    world = scale * P @ A.T
    trans = world[:, idx[0]]
    _, Pfk = fk(L, off, trans)
    mapped = [j for j in range(22) if idx[j] is not None]
    fk_error = np.linalg.norm(Pfk[:, mapped] - world[:, [idx[j] for j in mapped]], axis=-1).max()
    return L, trans, off, fk_error

def resample(L, trans, fps):
    T = L.shape[0]
    if abs(fps / 60 - round(fps / 60)) < 1e-9 and fps >= 60:
        k = int(round(fps / 60)); return L[::k], trans[::k]
    n = int(np.floor((T - 1) * 60 / fps + 1e-9)) + 1
    Lo, to = np.zeros((n,) + L.shape[1:]), np.zeros((n, 3))
    for k in range(n):
        u = k * fps / 60; i0 = min(int(np.floor(u)), T - 2); a = u - i0
        for j in range(L.shape[1]):
            Lo[k, j] = L[i0, j] @ rodrigues(a * log_rot(L[i0, j].T @ L[i0 + 1, j]))
        to[k] = (1 - a) * trans[i0] + a * trans[i0 + 1]
    return Lo, to

mode, d = sys.argv[1], sys.argv[2]
S = make_sources()
if mode == 'gen':
    for rel, (s, naming, scale) in S.items():
        path = d + ('/robot/' if naming == 'robot' else '/bvh/') + rel
        os.makedirs(os.path.dirname(path), exist_ok=True)
        data = s.text().encode()
        open(path, 'wb').write(gzip.compress(data) if path.endswith('.gz') else data)
    open(d + '/bvh/bad.bvh', 'w').write('HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0\n')
    json.dump(dict(zip(SMPL_NAMES, MAPS['robot'])), open(d + '/robot/map.json', 'w'))
else:
    out, names = sys.argv[3], sys.argv[4].split(',')
    for rel in names:
        s, naming, scale = S[rel]
        L, trans, off, fk_error = retarget(s, MAPS[naming], scale)
        L60, t60 = resample(L, trans, s.fps)
        npz = out + '/' + rel.replace('.gz', '').replace('.bvh', '.npz')
        z = check_sequence(npz, L60, t60, off, 60.0)
        close(npz + ' fk_error', z['fk_error'], fk_error, 1e-5)
        if rel == 'bandai/spin.bvh':
            k = np.arange(1, 2 * s.T - 1) * np.radians(10)         # slerp midpoints: 10 deg steps
            e = np.stack([np.cos(k), np.sin(k), 0 * k, -np.sin(k), np.cos(k), 0 * k], 1)
            close('spin l_elbow 6D', z['rotation_local'][:, 18 * 6:19 * 6], e)
            close('spin head height (z-up, m)', z['joints_world'][:, 15, 2], np.full(len(k), 1.38))
            close('spin pelvis height', z['joints_world'][:, 0, 2], np.full(len(k), 0.90))
        if rel == 'cmu/131_like.bvh':                          # what folding LHipJoint loses
            o = np.array(CMU[2][2])
            want = 2 * np.linalg.norm(o[:2]) * np.sin(np.radians(80) / 2) * 0.056444
            close('cmu fk_error (analytic)', z['fk_error'], want, 1e-5)
        elif fk_error > 1e-5:
            sys.exit('%s: fk error %g, expected ~0' % (rel, fk_error))
    print('ok')
)PY";

class PrepareBvh : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!test::have_numpy()) GTEST_SKIP() << "/usr/bin/python3 with numpy is not available";
    auto gen = script("gen", dir.path());
    ASSERT_EQ(gen.status, 0) << gen.output;
    options.inputs = {dir / "bvh"};
    common.out_dir = dir / "out";
    common.quiet = true;
    common.threads = 2;
  }
  test::ScriptResult script(const std::string& mode, const std::string& args) {
    return test::run_python(dir / "bvh_ref.py", std::string(test::kNumpyReference) + kBvhScript,
                            mode + " " + args);
  }
  std::map<std::string, const data::FileOutcome*> by_output(const data::PrepareReport& r) {
    std::map<std::string, const data::FileOutcome*> out;
    for (const auto& f : r.files) out[f.output] = &f;
    return out;
  }
  test::ScratchDir dir;
  data::BvhOptions options;
  data::PrepareCommon common;
};

const std::string kGenerated =
    "bandai/dataset-2_walk_normal_001.bvh.gz,bandai/spin.bvh,cmu/131_like.bvh,mixamo/m.bvh";

TEST_F(PrepareBvh, MatchesNumpyRetargetingAndSkipsTheBadFile) {
  auto report = data::prepare_bvh(options, common);
  EXPECT_EQ(report.sequences, 4) << report.summary();
  EXPECT_EQ(report.written, 4);
  ASSERT_EQ(report.skipped, 1);
  EXPECT_NE(report.files.back().source.find("bad.bvh"), std::string::npos);
  EXPECT_FALSE(report.files.back().reason.empty());
  EXPECT_FALSE(fs::exists(common.out_dir + "/bad.npz"));

  auto f = by_output(report);
  ASSERT_EQ(f.count("bandai/dataset-2_walk_normal_001.npz"), 1u);
  EXPECT_EQ(f["bandai/dataset-2_walk_normal_001.npz"]->units, "centimetres");
  EXPECT_EQ(f["cmu/131_like.npz"]->units, "CMU units");
  EXPECT_EQ(f["mixamo/m.npz"]->units, "metres");
  // Frame counts: 30 fps x6 -> 11 at 60 -> 10; 30 x5 -> 9 -> 8; 120 x9 -> 5 -> 4; 50 x6 -> 7 -> 6.
  EXPECT_EQ(f["bandai/dataset-2_walk_normal_001.npz"]->frames, 10);
  EXPECT_EQ(f["bandai/spin.npz"]->frames, 8);
  EXPECT_EQ(f["cmu/131_like.npz"]->frames, 4);
  EXPECT_EQ(f["mixamo/m.npz"]->frames, 6);
  EXPECT_LT(f["bandai/dataset-2_walk_normal_001.npz"]->fk_error, 1e-5);
  EXPECT_GT(f["cmu/131_like.npz"]->fk_error, 0.1);  // LHipJoint's turn is folded away

  auto check = script("check", dir.path() + " " + common.out_dir + " " + kGenerated);
  EXPECT_EQ(check.status, 0) << check.output;

  std::ifstream in(common.out_dir + "/manifest.json");
  auto manifest = nlohmann::json::parse(in);
  EXPECT_EQ(manifest["totals"]["sequences"], 4);
  EXPECT_EQ(manifest["totals"]["frames"], 28);
  EXPECT_EQ(manifest["skipped"].size(), 1u);
  EXPECT_EQ(manifest["sequences"][0]["kind"], "bvh");
}

TEST_F(PrepareBvh, RerunSkipsUpToDateOutputs) {
  auto first = data::prepare_bvh(options, common);
  ASSERT_EQ(first.written, 4);
  auto second = data::prepare_bvh(options, common);
  EXPECT_EQ(second.written, 0);
  EXPECT_EQ(second.up_to_date, 4);
  EXPECT_EQ(second.frames, first.frames);
  EXPECT_EQ(second.skipped, 1);  // the bad file is reported again
  // Up-to-date entries keep what their conversion said, in the report and the manifest.
  for (const auto& f : first.files) {
    if (f.status == "skipped") continue;
    EXPECT_FALSE(f.units.empty()) << f.output;
    EXPECT_EQ(by_output(second)[f.output]->units, f.units) << f.output;
    EXPECT_EQ(by_output(second)[f.output]->resampling, f.resampling) << f.output;
  }
  std::ifstream manifest_file(second.manifest_path);
  const auto manifest = nlohmann::json::parse(manifest_file);
  for (const auto& entry : manifest["sequences"]) EXPECT_TRUE(entry.contains("units")) << entry.dump();

  // A newer input is converted again, and only that one.
  const std::string spin = dir / "bvh/bandai/spin.bvh";
  fs::last_write_time(spin,
                      fs::last_write_time(common.out_dir + "/bandai/spin.npz") + std::chrono::seconds(5));
  auto third = data::prepare_bvh(options, common);
  EXPECT_EQ(third.written, 1);
  EXPECT_EQ(third.up_to_date, 3);

  // Other options make every output stale.
  options.scale = 0.02;
  auto fourth = data::prepare_bvh(options, common);
  EXPECT_EQ(fourth.written, 4);
  EXPECT_EQ(by_output(fourth)["cmu/131_like.npz"]->units, "--scale 0.02");
}

TEST_F(PrepareBvh, UnknownNamingNeedsAMap) {
  options.inputs = {dir / "robot/robot.bvh"};
  auto without = data::prepare_bvh(options, common);
  ASSERT_EQ(without.skipped, 1);
  EXPECT_NE(without.files[0].reason.find("unknown skeleton naming"), std::string::npos)
      << without.files[0].reason;
  options.map_path = dir / "robot/map.json";
  auto with = data::prepare_bvh(options, common);
  ASSERT_EQ(with.written, 1) << with.summary();
  EXPECT_LT(with.files[0].fk_error, 1e-5);
  EXPECT_EQ(with.files[0].frames, 3);  // 60 fps as is, first frame dropped
  auto check = script("check", dir.path() + " " + common.out_dir + " robot.bvh");
  EXPECT_EQ(check.status, 0) << check.output;
}

// Direct checks on parsed text: a Bandai-named y-up T-pose in centimetres, 60 fps, 3 frames.
struct TextJoint {
  const char* name;
  int parent;
  double x, y, z;
};
const TextJoint kBandai[] = {
    {"Hips", -1, 0, 90, 0},        {"Spine", 0, 0, 15, 0},       {"Chest", 1, 0, 10, 0},
    {"Neck", 2, 0, 15, 0},         {"Head", 3, 0, 8, 0},         {"Shoulder_L", 2, 4, 12, 0},
    {"UpperArm_L", 5, 12, 0, 0},   {"LowerArm_L", 6, 25, 0, 0},  {"Hand_L", 7, 22, 0, 0},
    {"Shoulder_R", 2, -4, 12, 0},  {"UpperArm_R", 9, -12, 0, 0}, {"LowerArm_R", 10, -25, 0, 0},
    {"Hand_R", 11, -22, 0, 0},     {"UpperLeg_L", 0, 9, -5, 0},  {"LowerLeg_L", 13, 0, -40, 0},
    {"Foot_L", 14, 0, -40, 0},     {"Toes_L", 15, 0, -5, 12},    {"UpperLeg_R", 0, -9, -5, 0},
    {"LowerLeg_R", 17, 0, -40, 0}, {"Foot_R", 18, 0, -40, 0},    {"Toes_R", 19, 0, -5, 12}};
constexpr int kBandaiJoints = sizeof(kBandai) / sizeof(kBandai[0]);

void emit_joint(std::string& out, int j, int depth) {
  const std::string ind(depth, '\t');
  const auto& jt = kBandai[j];
  out += ind + (jt.parent < 0 ? "ROOT " : "JOINT ") + jt.name + "\n" + ind + "{\n";
  out += ind + "\tOFFSET " + std::to_string(jt.x) + " " + std::to_string(jt.y) + " " + std::to_string(jt.z) +
         "\n";
  out += ind + (jt.parent < 0 ? "\tCHANNELS 6 Xposition Yposition Zposition " : "\tCHANNELS 3 ") +
         "Zrotation Xrotation Yrotation\n";
  bool leaf = true;
  for (int k = j + 1; k < kBandaiJoints; ++k)
    if (kBandai[k].parent == j) {
      leaf = false;
      emit_joint(out, k, depth + 1);
    }
  if (leaf) out += ind + "\tEnd Site\n" + ind + "\t{\n" + ind + "\t\tOFFSET 0 1 0\n" + ind + "\t}\n";
  out += ind + "}\n";
}

// Joints are listed in depth-first order, so channel columns follow the array.
std::string bandai_text() {
  std::string text = "HIERARCHY\n";
  emit_joint(text, 0, 0);
  text += "MOTION\nFrames: 3\nFrame Time: 0.0166667\n";
  const int channels = 6 + (kBandaiJoints - 1) * 3;
  for (int t = 0; t < 3; ++t) {
    for (int c = 0; c < channels; ++c)
      text += std::to_string(c == 1 ? 90.0 : c >= 6 ? 5.0 * ((c * 7 + t) % 5) : 0.0) + " ";
    text += "\n";
  }
  return text;
}

TEST(BvhRetarget, MissingSpineJointIsZeroLengthIdentity) {
  auto motion = io::parse_bvh(bandai_text(), "bandai.bvh");
  auto result = data::retarget_bvh(motion, "bandai.bvh");
  EXPECT_EQ(result.map.naming, "bandai-namco");
  EXPECT_EQ(result.map.source[6], "");
  EXPECT_EQ(result.units.name, "centimetres");
  EXPECT_LT(result.fk_error, 1e-6);
  const auto& seq = result.sequence;
  ASSERT_EQ(seq.num_frames(), 2);
  EXPECT_TRUE(at::allclose(seq.skeleton.offsets[6], at::zeros({3})));
  EXPECT_TRUE(at::allclose(seq.rotation_local.narrow(1, 6 * 6, 6),
                           at::tensor({1.f, 0.f, 0.f, 0.f, 1.f, 0.f}).expand({2, 6})));
  // spine3 (Chest) hangs 10 cm above the zero-length spine2, which sits on spine1 (Spine).
  EXPECT_TRUE(at::allclose(seq.skeleton.offsets[9], at::tensor({0.f, 0.1f, 0.f}), 1e-6, 1e-6));
  EXPECT_TRUE(at::allclose(seq.joints_world.select(1, 6), seq.joints_world.select(1, 3)));
  // y-up to z-up: the head is above the pelvis along z.
  auto up = seq.joints_world.select(1, 15) - seq.joints_world.select(1, 0);
  EXPECT_GT(up.select(1, 2).min().item<double>(), 0.3);
}

TEST(BvhRetarget, MapErrorsNameTheProblem) {
  auto motion = io::parse_bvh(bandai_text(), "bandai.bvh");
  auto map = data::detect_joint_map(motion, "bandai.bvh");
  data::BvhRetargetOptions options;
  options.map = &map;
  map.source[15] = "Nose";
  EXPECT_THROW(
      {
        try {
          data::retarget_bvh(motion, "bandai.bvh", options);
        } catch (const Error& e) {
          EXPECT_NE(std::string(e.what()).find("head = 'Nose'"), std::string::npos) << e.what();
          throw;
        }
      },
      Error);
  map = data::detect_joint_map(motion, "bandai.bvh");
  std::swap(map.source[18], map.source[20]);  // elbow below the wrist
  EXPECT_THROW(data::retarget_bvh(motion, "bandai.bvh", options), Error);
  map = data::detect_joint_map(motion, "bandai.bvh");
  map.source[20] = "";
  EXPECT_THROW(data::retarget_bvh(motion, "bandai.bvh", options), Error);
}

TEST(BvhRetarget, ScaleOverrideAndUnitDetection) {
  auto motion = io::parse_bvh(bandai_text(), "bandai.bvh");
  data::BvhRetargetOptions options;
  options.scale = 0.02;
  auto result = data::retarget_bvh(motion, "bandai.bvh", options);
  EXPECT_EQ(result.units.metres_per_unit, 0.02);
  EXPECT_NEAR(result.sequence.skeleton.offsets[15][1].item<double>(), 0.16,
              1e-6);  // head: 8 units up (y, source frame)
  auto map = data::detect_joint_map(motion, "bandai.bvh");
  EXPECT_NEAR(data::detect_units(motion, map, "bandai.bvh").metres_per_unit, 0.01, 0);
}

TEST(Resample, StridesAndSlerp) {
  auto local = at::eye(3, at::kDouble).repeat({9, 2, 1, 1});
  auto trans = at::arange(27, at::kDouble).reshape({9, 3});
  auto stride = data::resample(local, trans, 120.0);
  EXPECT_EQ(stride.local_rotations.size(0), 5);
  EXPECT_TRUE(at::equal(stride.trans[1], trans[2]));
  auto same = data::resample(local, trans, 60.0);
  EXPECT_EQ(same.method, "as is");
  auto up = data::resample(local, trans, 1 / 0.0333333);  // a BVH frame time, taken as 30 fps
  EXPECT_EQ(up.local_rotations.size(0), 17);
  EXPECT_TRUE(at::allclose(up.trans[1], (trans[0] + trans[1]) / 2));
}

TEST(AssignSplits, FractionsGroupsHoldoutAndSeed) {
  std::vector<std::string> keys;
  const char* styles[] = {"active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful"};
  for (int i = 0; i < 140; ++i)
    keys.push_back(std::string("dataset-2_walk_") + styles[i % 7] + "_" + std::to_string(i) + ".npz");
  data::SplitOptions o;
  auto by_file = data::assign_splits(keys, o);
  EXPECT_EQ(std::count(by_file.begin(), by_file.end(), "test"), 14);
  EXPECT_EQ(std::count(by_file.begin(), by_file.end(), "validation"), 14);
  EXPECT_EQ(data::assign_splits(keys, o), by_file);  // deterministic
  o.seed = 7;
  EXPECT_NE(data::assign_splits(keys, o), by_file);

  o.group_regex = "_walk_([a-z]+)_";
  o.val_fraction = o.test_fraction = 0.15;  // 1 of 7 styles each
  auto grouped = data::assign_splits(keys, o);
  std::map<std::string, std::set<std::string>> splits_of_style;
  for (size_t i = 0; i < keys.size(); ++i) splits_of_style[styles[i % 7]].insert(grouped[i]);
  int val_styles = 0, test_styles = 0;
  for (const auto& [style, splits] : splits_of_style) {
    EXPECT_EQ(splits.size(), 1u) << style;
    val_styles += splits.count("validation");
    test_styles += splits.count("test");
  }
  EXPECT_EQ(val_styles, 1);
  EXPECT_EQ(test_styles, 1);

  o = {};
  o.val_fraction = o.test_fraction = 0;
  o.rules = {{"validation", "_elderly_"}};
  auto held = data::assign_splits(keys, o);
  for (size_t i = 0; i < keys.size(); ++i) EXPECT_EQ(held[i], i % 7 == 1 ? "validation" : "train") << keys[i];
  // Named rules before the fractions, the first match winning: a whole content and a style.
  o.rules = {{"content", "raise-up-"}, {"validation", "_elderly_"}};
  std::vector<std::string> mixed;
  for (int i = 0; i < 140; ++i)
    mixed.push_back(std::string("dataset-2_") + (i % 2 ? "raise-up-both-hands_" : "walk_") + styles[i % 7] +
                    "_" + std::to_string(i) + ".npz");
  auto named = data::assign_splits(mixed, o);
  for (size_t i = 0; i < mixed.size(); ++i)
    EXPECT_EQ(named[i], i % 2 ? "content" : i % 7 == 1 ? "validation" : "train") << mixed[i];
  o.rules = {{"bad/name", "x"}};
  EXPECT_THROW(data::assign_splits(keys, o), Error);
  o.group_regex = "(";
  EXPECT_THROW(data::assign_splits(keys, o), Error);
}

}  // namespace
