// Each training loss term against values worked out by hand on a 4-joint body:
//   parents -1 0 1 1; offsets j1 (1,0,0) from the root, j2 (1,0,0) from j1, j3 (0,1,0) from j1.
// With every rotation the identity (root at the origin): j1 (1,0,0), j2 (2,0,0), j3 (1,1,0).
// Turning j1 by 90 degrees about z moves j2 to (1,1,0) and j3 to (0,0,0).
#include <gtest/gtest.h>

#include <ATen/CPUGeneratorImpl.h>

#include <cmath>

#include "train/dataset.h"
#include "train/losses.h"

namespace sage::train {
namespace {

const std::vector<int> kParents{-1, 0, 1, 1};

torch::Tensor offsets(int64_t batch) {
  // The root's offset (its rest position) must not matter: the root sits at the origin.
  auto o = torch::tensor({5.f, 5.f, 5.f, 1.f, 0.f, 0.f, 1.f, 0.f, 0.f, 0.f, 1.f, 0.f}).view({1, 4, 3});
  return o.expand({batch, 4, 3}).clone();
}

torch::Tensor identity_6d() { return torch::tensor({1.f, 0.f, 0.f, 0.f, 1.f, 0.f}); }
// Rz(90): column 0 = (0,1,0), column 1 = (-1,0,0).
torch::Tensor turn_6d() { return torch::tensor({0.f, 1.f, 0.f, -1.f, 0.f, 0.f}); }
// Not a rotation's 6D, but Gram-Schmidt makes it the identity: a pure 6D error of norm sqrt(2)
// that leaves every position unchanged.
torch::Tensor scaled_identity_6d() { return torch::tensor({2.f, 0.f, 0.f, 0.f, 2.f, 0.f}); }

// (1, 4*6) body: the root as given, j1 turned or not, j2 and j3 identity.
torch::Tensor body(const torch::Tensor& root, bool turned) {
  return torch::cat({root, turned ? turn_6d() : identity_6d(), identity_6d(), identity_6d()}).view({1, 24});
}

TEST(TrainLosses, BodyPositionsPutTheRootAtTheOriginOnEachSamplesBody) {
  torch::Tensor rotations =
      torch::stack({body(identity_6d(), false), body(identity_6d(), true)}).view({2, 4, 6});
  torch::Tensor o = offsets(2);
  o[1] *= 2;  // a second body twice as large
  torch::Tensor p = body_positions(rotations, o, kParents);
  torch::Tensor expected = torch::tensor({0.f, 0.f, 0.f, 1.f, 0.f, 0.f, 2.f, 0.f, 0.f, 1.f, 1.f, 0.f,
                                          0.f, 0.f, 0.f, 2.f, 0.f, 0.f, 2.f, 2.f, 0.f, 0.f, 0.f, 0.f})
                               .view({2, 4, 3});
  EXPECT_TRUE(torch::allclose(p, expected, 1e-5, 1e-6)) << p;
}

TEST(TrainLosses, ScatterPartLeavesOtherJointsAtTheIdentity) {
  torch::Tensor part = torch::stack({turn_6d(), turn_6d()}).view({1, 2, 6});
  torch::Tensor full = scatter_part(part, {1, 3}, 4);
  EXPECT_TRUE(torch::equal(full[0][0], identity_6d()));
  EXPECT_TRUE(torch::equal(full[0][1], turn_6d()));
  EXPECT_TRUE(torch::equal(full[0][2], identity_6d()));
  EXPECT_TRUE(torch::equal(full[0][3], turn_6d()));
}

TEST(TrainLosses, VqvaeTermsMatchHandValues) {
  // Part = joints 0, 1, 2 (root included); j3 lies outside the part. Prediction: root with a
  // pure 6D error, j1 turned. Observed: head = j2, hand = j3, the true body moved by (8,0,0).
  const std::vector<int64_t> part{0, 1, 2};
  torch::Tensor predicted = torch::cat({scaled_identity_6d(), turn_6d(), identity_6d()}).view({1, 18});
  torch::Tensor target = torch::cat({identity_6d(), identity_6d(), identity_6d()}).view({1, 18});
  torch::Tensor observed = torch::tensor({10.f, 0.f, 0.f, 9.f, 1.f, 0.f}).view({1, 2, 3});
  ObservedJoints joints{2, {3}};
  VqvaeLossWeights w;
  LossTerms t = vqvae_loss(predicted, target, torch::tensor(0.4f), part, offsets(1), kParents, observed,
                           joints, w, true);
  // recon: root: two elements off by 1 -> SmoothL1 0.5 each, mean over 6 = 1/6, x0.2;
  //        others: j1 has four elements off by 1 -> 2.0 over 12 elements.
  const double recon = 0.2 / 6 + 2.0 / 12;
  // fk over part joints: only j2 moves, by (-1,1,0) -> 1.0 over 9 elements.
  const double fk = 1.0 / 9;
  // hand: predicted j3 placed by the head: (0,0,0) - (1,1,0) + (10,0,0) = (9,-1,0) against
  // (9,1,0): one element off by 2 -> 1.5 over 3.
  const double hand = 0.5;
  EXPECT_NEAR(term(t, "recon").item<double>(), recon, 1e-6);
  EXPECT_NEAR(term(t, "fk").item<double>(), fk, 1e-6);
  EXPECT_NEAR(term(t, "hand").item<double>(), hand, 1e-6);
  EXPECT_NEAR(term(t, "vq").item<double>(), 0.4, 1e-6);
  EXPECT_NEAR(term(t, "total").item<double>(), recon + 0.25 * 0.4 + 5 * fk + 5 * hand, 1e-5);

  // The lower part has no hand term.
  LossTerms lower = vqvae_loss(predicted, target, torch::tensor(0.4f), part, offsets(1), kParents, observed,
                               joints, w, false);
  EXPECT_EQ(term(lower, "hand").item<double>(), 0.0);
  EXPECT_NEAR(term(lower, "total").item<double>(), recon + 0.1 + 5 * fk, 1e-5);
}

TEST(TrainLosses, DiffusionIsSmoothL1) {
  torch::Tensor a = torch::tensor({0.f, 0.f, 0.f, 0.f}), b = torch::tensor({0.5f, 2.f, 0.f, -1.f});
  // 0.5 * 0.25 = 0.125, 2 - 0.5 = 1.5, 0, 0.5 -> mean 0.53125
  EXPECT_NEAR(term(diffusion_loss(a, b), "total").item<double>(), 0.53125, 1e-7);
}

TEST(TrainLosses, DecoderTermsMatchHandValues) {
  torch::Tensor predicted = body(scaled_identity_6d(), true);
  torch::Tensor target = body(identity_6d(), false);
  DecoderLossWeights w;
  LossTerms t = decoder_loss(predicted, target, offsets(1), kParents, /*head_joint=*/2,
                             /*hand_joints=*/{3}, w);
  const double root = std::sqrt(2.0);
  const double joints = 2.0 / 3;  // j1's 6D error has norm 2; mean over 3 joints
  // Head-aligned errors: j0 (1,-1,0), j1 (1,-1,0), j2 0, j3 (0,-2,0).
  const double position = (2 * std::sqrt(2.0) + 2) / 4;
  const double fk = 2 * std::sqrt(2.0) / 4;  // j2 and j3 off by sqrt(2) each
  EXPECT_NEAR(term(t, "root").item<double>(), root, 1e-6);
  EXPECT_NEAR(term(t, "joints").item<double>(), joints, 1e-6);
  EXPECT_NEAR(term(t, "position").item<double>(), position, 1e-6);
  EXPECT_NEAR(term(t, "fk").item<double>(), fk, 1e-6);
  EXPECT_NEAR(term(t, "hand").item<double>(), 2.0, 1e-6);  // j3's head-aligned error
  EXPECT_NEAR(term(t, "total").item<double>(), 0.02 * root + joints + 5 * position, 1e-5);
  // The hand term weighs in only when asked (the released recipe has none).
  w.hand = 3;
  LossTerms with_hand = decoder_loss(predicted, target, offsets(1), kParents, 2, {3}, w);
  EXPECT_NEAR(term(with_hand, "total").item<double>(), 0.02 * root + joints + 5 * position + 6, 1e-5);
}

TEST(TrainLosses, RefinerTermsMatchHandValues) {
  // Five frames of the identity body; in the refined sequence j1 is turned at frame 3 only.
  const int64_t T = 5;
  torch::Tensor target = body(identity_6d(), false).repeat({T, 1}).unsqueeze(0);  // (1,5,24)
  torch::Tensor refined = target.clone();
  refined[0][3] = body(identity_6d(), true)[0];
  RefinerLossWeights w;
  LossTerms t = refiner_loss(refined, target, offsets(1), kParents, ObservedJoints{2, {3}}, w);
  const double recon = 2.0 / (T * 24);     // four elements off by 1 at one frame
  const double velocity = 4.0 / (4 * 24);  // two of the four differences carry the change
  const double stride = 2.0 / 24;          // frames 0 and 3: one difference
  const double fk = 2 * std::sqrt(2.0) / (T * 4);
  const double hand = 1.5 / (T * 2 * 3);  // j3 off by (0,-2,0) at frame 3, head (j2) exact
  // Third differences p[t+3] - 3p[t+2] + 3p[t+1] - p[t] at t = 0, 1 hold the frame-3 change
  // (j2 (-1,1,0), j3 (-1,-1,0)) with weights 1 and -3: norms sqrt(2) and 3 sqrt(2) per joint.
  const double jitter = (2 * std::sqrt(2.0) + 6 * std::sqrt(2.0)) / 8;
  EXPECT_NEAR(term(t, "recon").item<double>(), recon, 1e-7);
  EXPECT_NEAR(term(t, "velocity").item<double>(), velocity, 1e-7);
  EXPECT_NEAR(term(t, "stride_velocity").item<double>(), stride, 1e-7);
  EXPECT_NEAR(term(t, "fk").item<double>(), fk, 1e-6);
  EXPECT_NEAR(term(t, "hand").item<double>(), hand, 1e-7);
  EXPECT_NEAR(term(t, "jitter").item<double>(), jitter, 1e-5);
  EXPECT_NEAR(term(t, "total").item<double>(),
              0.01 * recon + 60 * velocity + 20 * stride + 0.01 * fk + 0.01 * hand + 0.03 * jitter, 1e-5);
}

TEST(TrainMasking, MasksWholeJointsButNeverTheRoot) {
  torch::Tensor x = torch::randn({3, 4, 5, 6});
  torch::Tensor all = mask_part_joints(x, 0, 1.0, 0.01);
  EXPECT_TRUE(torch::equal(all.select(2, 0), x.select(2, 0)));
  EXPECT_TRUE(torch::allclose(all.narrow(2, 1, 4), torch::full({3, 4, 4, 6}, 0.01f)));
  EXPECT_TRUE(torch::equal(mask_part_joints(x, 0, 0.0, 0.01), x));
  // Half the joints on average, each one whole over the window.
  torch::Tensor big = torch::randn({400, 4, 5, 6});
  torch::Tensor half = mask_part_joints(big, 0, 0.5, 0.01, at::detail::createCPUGenerator(3));
  torch::Tensor hit = (half == 0.01f).all(-1);  // (B, N, P)
  EXPECT_TRUE(torch::equal(hit.all(1), hit.any(1)));
  const double fraction = hit.select(1, 0).narrow(1, 1, 4).to(torch::kFloat).mean().item<double>();
  EXPECT_NEAR(fraction, 0.5, 0.05);
}

}  // namespace
}  // namespace sage::train
