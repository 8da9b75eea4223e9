#include "train/losses.h"

#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::train {

namespace F = torch::nn::functional;

namespace {

torch::Tensor smooth_l1(const torch::Tensor& a, const torch::Tensor& b) {
  return F::smooth_l1_loss(a, b, F::SmoothL1LossFuncOptions().reduction(torch::kMean));
}

// Mean Euclidean norm over the last dimension.
torch::Tensor mean_norm(const torch::Tensor& difference) { return difference.norm(2, -1).mean(); }

torch::Tensor index(const std::vector<int64_t>& values, const torch::Device& device) {
  return torch::tensor(values, torch::TensorOptions().dtype(torch::kLong)).to(device);
}

// Positions with the head joint moved to the origin: the difference of two such bodies is the
// difference after placing both heads on the same observed point.
torch::Tensor head_relative(const torch::Tensor& positions, int64_t head) {
  return positions - positions.select(-2, head).unsqueeze(-2);
}

}  // namespace

const torch::Tensor& term(const LossTerms& terms, const std::string& name) {
  for (const auto& [key, value] : terms)
    if (key == name) return value;
  fail("loss terms", "no term named '" + name + "'");
}

torch::Tensor body_positions(const torch::Tensor& rotations_6d, const torch::Tensor& offsets,
                             const std::vector<int>& parents) {
  const int64_t J = int64_t(parents.size());
  TORCH_CHECK(rotations_6d.size(-2) == J && rotations_6d.size(-1) == 6,
              "body_positions: expected rotations (..., ", J, ", 6), got ", rotations_6d.sizes());
  torch::Tensor rotations = geo::sixd_to_matrix(rotations_6d);
  // The root's own offset is its rest position; at the origin it contributes nothing.
  torch::Tensor bones = offsets.to(rotations.options()).clone();
  bones.select(-2, 0).zero_();
  std::vector<int64_t> shape(rotations_6d.sizes().begin(), rotations_6d.sizes().end() - 1);
  shape.push_back(3);
  return geo::forward_kinematics(parents, rotations, bones.expand(shape)).positions;
}

torch::Tensor scatter_part(const torch::Tensor& part_6d, const std::vector<int64_t>& part_joints,
                           int64_t joints) {
  std::vector<int64_t> shape(part_6d.sizes().begin(), part_6d.sizes().end() - 2);
  shape.push_back(joints);
  shape.push_back(6);
  // 6D of the identity: columns (1,0,0) and (0,1,0).
  torch::Tensor identity = torch::tensor({1.f, 0.f, 0.f, 0.f, 1.f, 0.f}, part_6d.options());
  torch::Tensor full = identity.expand(shape).clone();
  return full.index_copy(-2, index(part_joints, part_6d.device()), part_6d);
}

LossTerms vqvae_loss(const torch::Tensor& predicted, const torch::Tensor& target,
                     const torch::Tensor& quantizer_loss, const std::vector<int64_t>& part_joints,
                     const torch::Tensor& offsets, const std::vector<int>& parents,
                     const torch::Tensor& observed_positions, const ObservedJoints& observed,
                     const VqvaeLossWeights& weights, bool hand_term) {
  const int64_t B = predicted.size(0), P = int64_t(part_joints.size()), J = int64_t(parents.size());
  torch::Tensor pred = predicted.reshape({B, P, 6}), gt = target.reshape({B, P, 6});

  // Root joint x root weight + the other part joints (all joints when the part has no root).
  std::vector<int64_t> others;
  int64_t root_slot = -1;
  for (int64_t i = 0; i < P; ++i) {
    if (part_joints[i] == 0)
      root_slot = i;
    else
      others.push_back(i);
  }
  torch::Tensor recon;
  if (root_slot < 0) {
    recon = smooth_l1(pred, gt);
  } else {
    torch::Tensor other_slots = index(others, pred.device());
    recon = weights.root * smooth_l1(pred.select(1, root_slot), gt.select(1, root_slot)) +
            (others.empty() ? torch::zeros({}, pred.options())
                            : smooth_l1(pred.index_select(1, other_slots), gt.index_select(1, other_slots)));
  }

  torch::Tensor part = index(part_joints, pred.device());
  torch::Tensor pred_pos = body_positions(scatter_part(pred, part_joints, J), offsets, parents);
  torch::Tensor gt_pos = body_positions(scatter_part(gt, part_joints, J), offsets, parents);
  torch::Tensor fk = smooth_l1(pred_pos.index_select(1, part), gt_pos.index_select(1, part));

  torch::Tensor hand = torch::zeros({}, pred.options());
  if (hand_term) {
    torch::Tensor placed =
        head_relative(pred_pos, observed.head) + observed_positions.select(1, 0).unsqueeze(1);
    torch::Tensor hands = index(observed.hands, pred.device());
    hand = smooth_l1(placed.index_select(1, hands),
                     observed_positions.narrow(1, 1, int64_t(observed.hands.size())));
  }
  torch::Tensor total = recon + weights.vq * quantizer_loss + weights.fk * fk + weights.hand * hand;
  return {{"total", total}, {"recon", recon}, {"vq", quantizer_loss}, {"fk", fk}, {"hand", hand}};
}

LossTerms diffusion_loss(const torch::Tensor& predicted, const torch::Tensor& target) {
  return {{"total", smooth_l1(predicted, target)}};
}

LossTerms decoder_loss(const torch::Tensor& predicted, const torch::Tensor& target,
                       const torch::Tensor& offsets, const std::vector<int>& parents, int64_t head_joint,
                       const std::vector<int64_t>& hand_joints, const DecoderLossWeights& weights) {
  const int64_t B = predicted.size(0), J = int64_t(parents.size());
  torch::Tensor pred = predicted.reshape({B, J, 6}), gt = target.reshape({B, J, 6});
  torch::Tensor root = mean_norm(pred.select(1, 0) - gt.select(1, 0));
  torch::Tensor joints = mean_norm(pred.narrow(1, 1, J - 1) - gt.narrow(1, 1, J - 1));
  torch::Tensor pred_pos = body_positions(pred, offsets, parents);
  torch::Tensor gt_pos = body_positions(gt, offsets, parents);
  torch::Tensor aligned_error = head_relative(pred_pos, head_joint) - head_relative(gt_pos, head_joint);
  torch::Tensor position = mean_norm(aligned_error);
  torch::Tensor hand = mean_norm(aligned_error.index_select(1, index(hand_joints, pred.device())));
  torch::Tensor fk = mean_norm(pred_pos - gt_pos).detach();
  torch::Tensor total =
      weights.root * root + weights.joints * joints + weights.position * position + weights.hand * hand;
  return {{"total", total},       {"root", root}, {"joints", joints},
          {"position", position}, {"hand", hand}, {"fk", fk}};
}

LossTerms refiner_loss(const torch::Tensor& refined, const torch::Tensor& target,
                       const torch::Tensor& offsets, const std::vector<int>& parents,
                       const ObservedJoints& observed, const RefinerLossWeights& weights) {
  const int64_t B = refined.size(0), T = refined.size(1), J = int64_t(parents.size());
  TORCH_CHECK(T >= 4, "refiner_loss: expected at least 4 frames, got ", T);
  torch::Tensor recon = smooth_l1(refined, target);
  auto diff = [](const torch::Tensor& x) {
    return x.narrow(1, 1, x.size(1) - 1) - x.narrow(1, 0, x.size(1) - 1);
  };
  torch::Tensor velocity = smooth_l1(diff(refined), diff(target));
  torch::Tensor strided_pred = refined.slice(1, 0, T, weights.stride);
  torch::Tensor strided_gt = target.slice(1, 0, T, weights.stride);
  torch::Tensor stride_velocity = strided_pred.size(1) >= 2 ? smooth_l1(diff(strided_pred), diff(strided_gt))
                                                            : torch::zeros({}, refined.options());

  torch::Tensor body = offsets.unsqueeze(1);  // one body per sequence, all frames
  torch::Tensor pred_pos = body_positions(refined.reshape({B, T, J, 6}), body, parents);
  torch::Tensor gt_pos = body_positions(target.reshape({B, T, J, 6}), body, parents);
  torch::Tensor fk = mean_norm(pred_pos - gt_pos);
  std::vector<int64_t> aligned{observed.head};
  aligned.insert(aligned.end(), observed.hands.begin(), observed.hands.end());
  torch::Tensor picked = index(aligned, refined.device());
  torch::Tensor hand = smooth_l1(head_relative(pred_pos, observed.head).index_select(2, picked),
                                 head_relative(gt_pos, observed.head).index_select(2, picked));
  torch::Tensor third = pred_pos.narrow(1, 3, T - 3) - 3 * pred_pos.narrow(1, 2, T - 3) +
                        3 * pred_pos.narrow(1, 1, T - 3) - pred_pos.narrow(1, 0, T - 3);
  torch::Tensor jitter = mean_norm(third);
  torch::Tensor total = weights.recon * recon + weights.velocity * velocity +
                        weights.stride_velocity * stride_velocity + weights.fk * fk + weights.hand * hand +
                        weights.jitter * jitter;
  return {{"total", total}, {"recon", recon}, {"velocity", velocity}, {"stride_velocity", stride_velocity},
          {"fk", fk},       {"hand", hand},   {"jitter", jitter}};
}

}  // namespace sage::train
