#pragma once
// The training losses of SAGE.md sections 3-6, as the released training scripts compute them.
// Positions come from forward kinematics on each sample's own body (the per-sequence skeleton
// offsets, (B, J, 3)) with the root at the origin; SmoothL1 is PyTorch's (beta 1, mean).
// Every function returns its terms by name, the weighted sum first as "total".
#include <torch/torch.h>

#include <string>
#include <utility>
#include <vector>

#include "geometry/skeleton.h"

namespace sage::train {

using LossTerms = std::vector<std::pair<std::string, torch::Tensor>>;

// The value of a named term (fails when absent).
const torch::Tensor& term(const LossTerms& terms, const std::string& name);

// Joint positions (..., J, 3) of 6D local rotations (..., J, 6) on bodies `offsets`
// (..., J, 3) (broadcast over the leading dimensions), root at the origin.
torch::Tensor body_positions(const torch::Tensor& rotations_6d, const torch::Tensor& offsets,
                             const std::vector<int>& parents);

// 6D rotations of one part (..., P, 6) placed in a full body (..., J, 6), every other joint at
// the identity (zero rotation).
torch::Tensor scatter_part(const torch::Tensor& part_6d, const std::vector<int64_t>& part_joints,
                           int64_t joints);

// The observed joints of the model: head first (it places the body), then the hands.
struct ObservedJoints {
  int64_t head = geo::smpl::kHead;
  std::vector<int64_t> hands{geo::smpl::kLeftWrist, geo::smpl::kRightWrist};
};

struct VqvaeLossWeights {
  double root = 0.2, vq = 0.25, fk = 5.0, hand = 5.0;
};

// Section 3 on the last frame. predicted/target (B, P*6) part rotations; quantizer_loss: the
// scalar commitment + contrastive term; observed_positions (B, 1 + hands, 3) world positions of
// head and hands from the sparse input. Terms: total, recon, vq, fk, hand (hand is 0 when
// `hand_term` is false: the lower part).
// recon = root_weight * SmoothL1(root) + SmoothL1(other part joints);
// fk = SmoothL1 of the part joints' positions, joints outside the part at zero rotation;
// hand = SmoothL1 of the hands after translating the predicted body's head onto the observed one.
LossTerms vqvae_loss(const torch::Tensor& predicted, const torch::Tensor& target,
                     const torch::Tensor& quantizer_loss, const std::vector<int64_t>& part_joints,
                     const torch::Tensor& offsets, const std::vector<int>& parents,
                     const torch::Tensor& observed_positions, const ObservedJoints& observed,
                     const VqvaeLossWeights& weights, bool hand_term);

// Section 4: SmoothL1 between predicted and target clean latents. Terms: total.
LossTerms diffusion_loss(const torch::Tensor& predicted, const torch::Tensor& target);

struct DecoderLossWeights {
  double root = 0.02, joints = 1.0, position = 5.0, hand = 0.0;
};

// Section 5 on the last frame: predicted/target (B, J*6), root first. Terms: total, root
// (mean ||root 6D error||), joints (mean ||6D error|| of the others), position (mean
// ||position error|| of all joints with both bodies' heads on the same point), hand (the same
// over `hand_joints` only: Hand PE; weight 0 in the released recipe) and fk (position error
// without head alignment; logged, not weighted).
LossTerms decoder_loss(const torch::Tensor& predicted, const torch::Tensor& target,
                       const torch::Tensor& offsets, const std::vector<int>& parents, int64_t head_joint,
                       const std::vector<int64_t>& hand_joints, const DecoderLossWeights& weights);

struct RefinerLossWeights {
  double recon = 0.01, velocity = 60.0, stride_velocity = 20.0, fk = 0.01, hand = 0.01, jitter = 0.03;
  int64_t stride = 3;
};

// Section 6 over sequences: refined/target (B, T, J*6), offsets (B, J, 3). Terms: total, recon
// (SmoothL1), velocity (SmoothL1 of 1-frame differences), stride_velocity (of differences
// `stride` frames apart, frames 0, s, 2s, ...), fk (mean ||position error||), hand (SmoothL1 of
// head and hands with both heads on the same point), jitter (mean ||third difference|| of the
// refined positions, per frame, not scaled by fps).
LossTerms refiner_loss(const torch::Tensor& refined, const torch::Tensor& target,
                       const torch::Tensor& offsets, const std::vector<int>& parents,
                       const ObservedJoints& observed, const RefinerLossWeights& weights);

}  // namespace sage::train
