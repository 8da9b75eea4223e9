// Forward kinematics on hand-built chains with known answers, and the SMPL constants.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "engine/config.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "sage/error.h"
#include "tensor_test_util.h"

using namespace sage::geo;

namespace {

using sage::test::kF64;

torch::Tensor rz90() {
  return torch::tensor({0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0}, kF64).view({3, 3});
}
torch::Tensor rx90() {
  return torch::tensor({1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0}, kF64).view({3, 3});
}

// root at (0,0,1), then two unit bones along +X.
Skeleton chain3() {
  Skeleton s;
  s.names = {"root", "mid", "tip"};
  s.parents = {-1, 0, 1};
  s.offsets = torch::tensor({0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0}, kF64).view({3, 3});
  return s;
}

}  // namespace

TEST(Skeleton, RestPositionsAndLookup) {
  auto s = chain3();
  EXPECT_LT(sage::test::max_abs_diff(
                s.rest_positions(),
                torch::tensor({0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 2.0, 0.0, 1.0}, kF64).view({3, 3})),
            1e-15);
  EXPECT_EQ(s.index_of("tip"), 2);
  EXPECT_EQ(s.index_of("nope"), -1);
  s.parents = {-1, 2, 1};
  EXPECT_THROW(s.validate("test"), sage::Error);
  s.parents = {-1, 0};
  EXPECT_THROW(s.validate("test"), sage::Error);
}

TEST(Fk, NinetyDegreeTurns) {
  auto s = chain3();
  // Root turns 90 degrees about Z: the chain points along +Y; mid turns another 90: tip at -X.
  auto local = torch::stack({rz90(), rz90(), torch::eye(3, kF64)});
  auto fk = forward_kinematics(s, local);
  auto expected = torch::tensor({0.0, 0.0, 1.0, 0.0, 1.0, 1.0, -1.0, 1.0, 1.0}, kF64).view({3, 3});
  EXPECT_LT(sage::test::max_abs_diff(fk.positions, expected), 1e-15);
  auto rz180 = torch::matmul(rz90(), rz90());
  EXPECT_LT(sage::test::max_abs_diff(fk.global_rotations, torch::stack({rz90(), rz180, rz180})), 1e-15);
  // Mid turning about X instead leaves the tip on the Y axis (bone along its own X axis, which is
  // world Y after the root turn); the tip's global rotation is Rz90 * Rx90.
  local = torch::stack({rz90(), rx90(), torch::eye(3, kF64)});
  fk = forward_kinematics(s, local, torch::tensor({10.0, 20.0, 30.0}, kF64));
  expected = torch::tensor({10.0, 20.0, 31.0, 10.0, 21.0, 31.0, 10.0, 22.0, 31.0}, kF64).view({3, 3});
  EXPECT_LT(sage::test::max_abs_diff(fk.positions, expected), 1e-14);
  EXPECT_LT(sage::test::max_abs_diff(fk.global_rotations[2], torch::matmul(rz90(), rx90())), 1e-15);
}

TEST(Fk, BranchingBatchedAndDifferentiable) {
  // A root with two children, batched over (2, 5) with random rotations: every child position
  // equals parent position + parent global rotation * offset.
  Skeleton s;
  s.names = {"root", "a", "b", "a2"};
  s.parents = {-1, 0, 0, 1};
  s.offsets = torch::tensor({0.1, 0.2, 0.3, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0}, kF64).view({4, 3});
  auto aa = (torch::randn({2, 5, 4, 3}, kF64)).requires_grad_(true);
  auto trans = torch::randn({2, 5, 3}, kF64);
  auto fk = forward_kinematics(s, axis_angle_to_matrix(aa), trans);
  ASSERT_EQ(fk.positions.sizes(), torch::IntArrayRef({2, 5, 4, 3}));
  auto G = fk.global_rotations, p = fk.positions;
  EXPECT_LT(sage::test::max_abs_diff(p.select(-2, 0), trans + s.offsets[0]), 1e-14);
  for (int j = 1; j < 4; ++j) {
    int parent = s.parents[j];
    auto expected =
        p.select(-2, parent) + torch::matmul(G.select(-3, parent), s.offsets[j].view({3, 1})).squeeze(-1);
    EXPECT_LT(sage::test::max_abs_diff(p.select(-2, j), expected), 1e-12) << "joint " << j;
  }
  auto grad = torch::autograd::grad({p.sum()}, {aa})[0];
  EXPECT_TRUE(torch::isfinite(grad).all().item<bool>());
  // Leaf rotations do not move any joint.
  EXPECT_EQ(grad.select(-2, 3).abs().max().item<double>(), 0.0);
  EXPECT_THROW(forward_kinematics(s, torch::zeros({5, 3, 3, 3}, kF64)), sage::Error);
  EXPECT_THROW(forward_kinematics(s, axis_angle_to_matrix(aa.detach()), torch::zeros({5, 3}, kF64)),
               sage::Error);
}

TEST(Fk, PerFrameTranslations) {
  auto s = chain3();
  auto local = torch::eye(3, kF64).expand({2, 3, 3, 3});
  auto translations = s.offsets.expand({2, 3, 3}).clone();
  translations[1][1][0] = 2.0;  // frame 1 stretches the first bone
  auto fk = forward_kinematics(s.parents, local, translations);
  EXPECT_DOUBLE_EQ(fk.positions[0][2][0].item<double>(), 2.0);
  EXPECT_DOUBLE_EQ(fk.positions[1][2][0].item<double>(), 3.0);
}

TEST(Smpl, ConstantsFollowSage) {
  using namespace smpl;
  EXPECT_EQ(std::string(kJointNames[15]), "head");
  EXPECT_EQ(std::string(kJointNames[21]), "r_wrist");
  EXPECT_EQ(kParents[15], 12);
  EXPECT_EQ(kParents[13], 9);
  EXPECT_EQ(kUpperPart.size(), 14u);
  EXPECT_EQ(kLowerPart.size(), 9u);
  EXPECT_EQ(kEvalUpper.size(), 13u);
  EXPECT_EQ(kObserved[0], 15);
  EXPECT_EQ(kObserved[2], 21);
  // Each named joint is the one of that name.
  const std::pair<int, const char*> named[] = {
      {kPelvis, "pelvis"},     {kLeftHip, "l_hip"},     {kRightHip, "r_hip"},     {kLeftKnee, "l_knee"},
      {kRightKnee, "r_knee"},  {kLeftAnkle, "l_ankle"}, {kRightAnkle, "r_ankle"}, {kLeftToe, "l_foot"},
      {kRightToe, "r_foot"},   {kNeck, "neck"},         {kHead, "head"},          {kLeftWrist, "l_wrist"},
      {kRightWrist, "r_wrist"}};
  for (const auto& [joint, name] : named) EXPECT_STREQ(kJointNames[size_t(joint)], name);
  // The model's default parts are these lists.
  const sage::engine::ModelConfig config;
  EXPECT_EQ(config.upper_joints, std::vector<int64_t>(kUpperPart.begin(), kUpperPart.end()));
  EXPECT_EQ(config.lower_joints, std::vector<int64_t>(kLowerPart.begin(), kLowerPart.end()));
  EXPECT_EQ(config.sparse_joints, std::vector<int64_t>(kObserved.begin(), kObserved.end()));
  // Every joint is in exactly one model part, except the root, which is in both.
  std::vector<int> count(kNumJoints, 0);
  for (int j : kUpperPart) count[j]++;
  for (int j : kLowerPart) count[j]++;
  for (int j = 0; j < kNumJoints; ++j) EXPECT_EQ(count[j], j == 0 ? 2 : 1) << j;
  auto joints = torch::randn({22, 3}, kF64);
  auto s = skeleton_from_rest_joints(joints);
  s.validate("smpl");
  EXPECT_LT(sage::test::max_abs_diff(s.rest_positions(), joints), 1e-14);
  auto fk = forward_kinematics(s, torch::eye(3, kF64).expand({22, 3, 3}));
  EXPECT_LT(sage::test::max_abs_diff(fk.positions, joints), 1e-14);
  EXPECT_THROW(skeleton_from_rest_joints(torch::zeros({21, 3})), sage::Error);
}
