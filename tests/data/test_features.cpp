// Sparse features and the canonical sequence on hand-built motions with known answers.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <filesystem>
#include <map>

#include "data/features.h"
#include "data/sequence.h"
#include "data_test_util.h"
#include "hostile_npz.h"
#include "geometry/rotation.h"
#include "io/npy.h"
#include "sage/error.h"
#include "tensor_test_util.h"

namespace {

using namespace sage;

using sage::test::rot_z;

// Head turns about z at `rate` rad per frame, wrists stay still; every joint moves by `v`.
struct HandBuilt {
  at::Tensor rotations, positions;
  double rate = 0.1;
  at::Tensor v = at::tensor({0.01, -0.02, 0.03}, at::kDouble);
  explicit HandBuilt(int T) {
    rotations = at::eye(3, at::kDouble).repeat({T, 3, 1, 1});
    positions = at::zeros({T, 3, 3}, at::kDouble);
    for (int t = 0; t < T; ++t) {
      rotations[t][0] = rot_z(rate * t);
      for (int k = 0; k < 3; ++k) positions[t][k] = at::full({3}, double(k)) + v * double(t);
    }
  }
};

TEST(SparseFeatures, HandBuiltRotationAndTranslationRates) {
  HandBuilt m(5);
  auto f = data::sparse_features(m.rotations, m.positions);
  ASSERT_EQ(f.sizes(), at::IntArrayRef({5, 54}));
  const double c = std::cos(m.rate), s = std::sin(m.rate);
  for (int t = 0; t < 5; ++t) {
    // rot 6D of the head: columns 0 and 1 of Rz(rate t).
    const double ct = std::cos(m.rate * t), st = std::sin(m.rate * t);
    auto expected_rot = at::tensor({ct, st, 0.0, -st, ct, 0.0}, at::kDouble);
    EXPECT_TRUE(at::allclose(f[t].narrow(0, 0, 6), expected_rot, 1e-12, 1e-12)) << t;
    // wrists: identity 6D.
    auto identity6 = at::tensor({1.0, 0.0, 0.0, 0.0, 1.0, 0.0}, at::kDouble);
    EXPECT_TRUE(at::allclose(f[t].narrow(0, 6, 6), identity6));
    EXPECT_TRUE(at::allclose(f[t].narrow(0, 12, 6), identity6));
    // drot of the head: Rz(rate) after frame 0, identity at frame 0.
    auto expected_drot = t == 0 ? identity6 : at::tensor({c, s, 0.0, -s, c, 0.0}, at::kDouble);
    EXPECT_TRUE(at::allclose(f[t].narrow(0, 18, 6), expected_drot, 1e-12, 1e-12)) << t;
    // positions, then per-frame velocity (zero at frame 0).
    EXPECT_TRUE(at::allclose(f[t].narrow(0, 36, 9), m.positions[t].reshape({9})));
    auto expected_dp = t == 0 ? at::zeros({9}, at::kDouble) : m.v.repeat({3});
    EXPECT_TRUE(at::allclose(f[t].narrow(0, 45, 9), expected_dp, 1e-12, 1e-12)) << t;
  }
}

TEST(SparseFeatures, ExplicitPreviousFrameMatchesTheFullSequence) {
  HandBuilt m(6);
  auto full = data::sparse_features(m.rotations, m.positions);
  auto tail = data::sparse_features(m.rotations.narrow(0, 3, 3), m.positions.narrow(0, 3, 3), m.rotations[2],
                                    m.positions[2]);
  EXPECT_TRUE(at::allclose(tail, full.narrow(0, 3, 3), 1e-12, 1e-12));
}

TEST(SparseFeatures, JointMajorRoundTrip) {
  auto f = at::arange(2 * 54, at::kDouble).reshape({2, 54});
  auto jm = data::sparse_to_joint_major(f);
  ASSERT_EQ(jm.sizes(), at::IntArrayRef({2, 3, 18}));
  // Left wrist (joint 1): rot at 6..11, drot at 24..29, p at 39..41, dp at 48..50.
  auto expected = at::cat({at::arange(6, 12), at::arange(24, 30), at::arange(39, 42), at::arange(48, 51)})
                      .to(at::kDouble);
  EXPECT_TRUE(at::equal(jm[0][1], expected));
  EXPECT_TRUE(at::equal(data::sparse_to_feature_major(jm), f));
}

TEST(SparseFeatures, RejectsBadShapes) {
  EXPECT_THROW(data::sparse_features(at::zeros({4, 2, 3, 3}), at::zeros({4, 2, 3})), Error);
  EXPECT_THROW(data::sparse_features(at::zeros({4, 3, 3, 3}), at::zeros({5, 3, 3})), Error);
}

TEST(RigidTransforms, PacksRotationAndPosition) {
  auto M =
      data::rigid_transforms(rot_z(0.3).unsqueeze(0), at::tensor({1.0, 2.0, 3.0}, at::kDouble).unsqueeze(0));
  EXPECT_TRUE(at::allclose(M[0].narrow(0, 0, 3).narrow(1, 0, 3), rot_z(0.3)));
  EXPECT_TRUE(at::allclose(M[0].select(1, 3), at::tensor({1.0, 2.0, 3.0, 1.0}, at::kDouble)));
  EXPECT_TRUE(at::allclose(M[0][3].narrow(0, 0, 3), at::zeros({3}, at::kDouble)));
}

geo::Skeleton test_skeleton() {
  // A little T-pose-ish body: each joint 0.1 m along a fixed direction from its parent.
  auto offsets = at::zeros({22, 3}, at::kDouble);
  for (int j = 0; j < 22; ++j) offsets[j] = at::tensor({0.02 * (j % 3), 0.1, 0.01 * j}, at::kDouble);
  offsets[0] = at::tensor({0.0, 0.0, 0.9}, at::kDouble);
  geo::Skeleton s;
  s.names.assign(geo::smpl::kJointNames.begin(), geo::smpl::kJointNames.end());
  s.parents.assign(geo::smpl::kParents.begin(), geo::smpl::kParents.end());
  s.offsets = offsets;
  return s;
}

TEST(BuildSequence, DropsFirstFrameAndKeepsTrueVelocities) {
  const int T = 4;
  const double rate = 0.2;
  auto skeleton = test_skeleton();
  auto local = at::eye(3, at::kDouble).repeat({T, 22, 1, 1});
  auto trans = at::zeros({T, 3}, at::kDouble);
  for (int t = 0; t < T; ++t) {
    local[t][0] = rot_z(rate * t);  // the whole body turns about z
    trans[t] = at::tensor({0.05 * t, 0.0, 0.0}, at::kDouble);
  }
  auto seq = data::build_sequence(local, trans, skeleton, 60.0, true);
  ASSERT_EQ(seq.num_frames(), T - 1);
  // Kept frame k is input frame k+1: root orientation angle rate*(k+1) about z.
  for (int k = 0; k < T - 1; ++k) {
    EXPECT_NEAR(seq.root_orient[k][2].item<double>(), rate * (k + 1), 1e-6);
    EXPECT_NEAR(seq.trans[k][0].item<double>(), 0.05 * (k + 1), 1e-6);
    // Head drot = Rz(rate) for every kept frame (also the first one: it has a predecessor).
    const double c = std::cos(rate), s = std::sin(rate);
    auto drot = seq.sparse[k].narrow(0, 18, 6).to(at::kDouble);
    EXPECT_TRUE(at::allclose(drot, at::tensor({c, s, 0.0, -s, c, 0.0}, at::kDouble), 1e-6, 1e-6));
  }
  // Root joint position = trans + offsets[0]; head transform carries the head's FK position.
  EXPECT_TRUE(at::allclose(seq.joints_world.select(1, 0).to(at::kDouble),
                           trans.narrow(0, 1, T - 1) + skeleton.offsets[0], 1e-6, 1e-6));
  EXPECT_TRUE(at::allclose(seq.head_transform.select(2, 3).narrow(1, 0, 3), seq.joints_world.select(1, 15)));
  EXPECT_TRUE(at::allclose(seq.sparse.narrow(1, 36, 3), seq.joints_world.select(1, 15)));
  // Identity body joints: 6D [1,0,0,0,1,0] and zero axis-angle.
  EXPECT_TRUE(
      at::allclose(seq.rotation_local[0].narrow(0, 6, 6), at::tensor({1.f, 0.f, 0.f, 0.f, 1.f, 0.f})));
  EXPECT_NEAR(seq.pose_body.abs().max().item<double>(), 0.0, 1e-7);
}

TEST(BuildSequence, WriteReadRoundTrip) {
  test::ScratchDir dir;
  auto skeleton = test_skeleton();
  auto local = geo::axis_angle_to_matrix(at::rand({3, 22, 3}, at::kDouble) - 0.5);
  auto seq = data::build_sequence(local, at::rand({3, 3}, at::kDouble), skeleton, 60.0, false);
  seq.source = "hand-built";
  seq.prepare_options = "options";
  seq.fk_error = 0.25;
  const std::string path = dir / "x.npz";
  data::write_sequence(path, seq);
  auto back = data::read_sequence(path);
  EXPECT_EQ(back.num_frames(), 3);
  EXPECT_TRUE(at::equal(back.rotation_local, seq.rotation_local));
  EXPECT_TRUE(at::equal(back.sparse, seq.sparse));
  EXPECT_TRUE(at::equal(back.head_transform, seq.head_transform));
  EXPECT_TRUE(at::allclose(back.skeleton.offsets, skeleton.offsets.to(at::kFloat)));
  EXPECT_EQ(back.skeleton.parents, skeleton.parents);
  EXPECT_EQ(back.source, "hand-built");
  EXPECT_EQ(back.prepare_options, "options");
  EXPECT_DOUBLE_EQ(back.fk_error, 0.25);
  EXPECT_DOUBLE_EQ(back.fps, 60.0);
}

// Non-finite or absurd values never reach a file, and a file holding them (written by other
// tools) is refused on reading, naming the key and the frame: training and evaluation only see
// finite sequences.
TEST(BuildSequence, NonFiniteOrAbsurdValuesAreNeitherWrittenNorRead) {
  test::ScratchDir dir;
  auto local = geo::axis_angle_to_matrix(at::rand({4, 22, 3}, at::kDouble) - 0.5);
  const auto good = data::build_sequence(local, at::rand({4, 3}, at::kDouble), test_skeleton(), 60.0, false);
  auto error_writing = [&](data::PreparedSequence seq) -> std::string {
    try {
      data::write_sequence(dir / "bad.npz", seq);
    } catch (const Error& e) {
      return e.what();
    }
    return "(written)";
  };
  auto joints = good;
  joints.joints_world = good.joints_world.clone();
  joints.joints_world[2][5][1] = INFINITY;
  EXPECT_EQ(error_writing(joints), dir / "bad.npz" +
                                       "[joints_world]: frame 2 holds NaN, Inf or a value beyond 1e4 m "
                                       "(a sequence must be finite to train or evaluate on)");
  auto far = good;
  far.trans = good.trans.clone();
  far.trans[3][0] = 2e4;
  EXPECT_NE(error_writing(far).find("[trans]: frame 3 holds"), std::string::npos);
  auto rate = good;
  rate.fps = 1e300;
  EXPECT_NE(error_writing(rate).find("[fps]: frame rate must be in (0, 1000]"), std::string::npos);
  EXPECT_FALSE(std::filesystem::exists(dir / "bad.npz"));

  // Written by another tool: NaN in the sparse input is refused on reading.
  data::write_sequence(dir / "good.npz", good);
  auto arrays = io::read_npz(dir / "good.npz");
  std::map<std::string, at::Tensor> tensors;
  std::map<std::string, std::string> strings;
  for (const auto& [key, value] : arrays)
    if (value.is_string())
      strings[key] = value.strings.front();
    else
      tensors[key] = value.tensor;
  tensors["sparse"] = tensors["sparse"].clone();
  tensors["sparse"][1][0] = NAN;
  sage::test::write_unchecked_npz(dir / "nan.npz", tensors, strings);
  try {
    data::read_sequence(dir / "nan.npz");
    FAIL() << "a NaN was read";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("nan.npz[sparse]: frame 1 holds NaN"), std::string::npos)
        << e.what();
  }
}

TEST(BuildSequence, RejectsNonSmplSkeletonAndShortInput) {
  auto skeleton = test_skeleton();
  auto local = at::eye(3, at::kDouble).repeat({1, 22, 1, 1});
  EXPECT_THROW(data::build_sequence(local, at::zeros({1, 3}), skeleton, 60, true), Error);
  auto wrong = skeleton;
  wrong.parents[15] = 9;
  EXPECT_THROW(data::build_sequence(local, at::zeros({1, 3}), wrong, 60, false), Error);
}

}  // namespace
