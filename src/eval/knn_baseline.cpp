#include "eval/knn_baseline.h"

#include <algorithm>
#include <string>
#include <utility>

#include "data/features.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "sage/error.h"

namespace sage::eval {
namespace {

// The scores are computed for kQueryBlock query frames against kTile training frames at a time (a
// 16 MB tile that stays in cache), and kept only as minima over chunks of kChunk training frames.
constexpr int64_t kQueryBlock = 256;
constexpr int64_t kTile = 16384;
constexpr int64_t kChunk = 64;
// Padding frames sit this far away in every feature: never among the nearest of real ones.
constexpr double kPadding = 1e15;
constexpr double kDistanceFloor = 1e-3;  // of the 1/distance weights

// Joint-major views of the sparse input: rotations (T,3,3,3), changes (T,3,3,3), positions and
// position changes (T,3,3), float64.
struct SparseParts {
  at::Tensor rotations, changes, positions, deltas;
};

SparseParts split_sparse(const at::Tensor& sparse, const std::string& where) {
  if (sparse.dim() != 2 || sparse.size(1) != data::kSparseFeatures)
    fail(where, "expected a sparse input (T,54), got " + std::to_string(sparse.dim()) + " dimensions");
  auto joints = data::sparse_to_joint_major(sparse.to(at::kCPU, at::kDouble));  // (T,3,18)
  return {geo::sixd_to_matrix(joints.narrow(-1, 0, 6)), geo::sixd_to_matrix(joints.narrow(-1, 6, 6)),
          joints.narrow(-1, 12, 3), joints.narrow(-1, 15, 3)};
}

// (T,3,3) applied to (T,J,3) vectors: H^T v per frame.
at::Tensor into_heading(const at::Tensor& heading, const at::Tensor& vectors) {
  return at::matmul(vectors, heading);  // rows v^T H = (H^T v)^T
}

}  // namespace

at::Tensor head_forward_votes(const data::PreparedSequence& sequence) {
  auto joints = sequence.joints_world.to(at::kDouble);
  auto left = joints.select(1, 1) - joints.select(1, 2);  // SMPL: 1 left hip, 2 right hip
  // left x up for up = +z: the floor direction the body faces.
  auto forward = at::stack({left.select(1, 1), -left.select(1, 0), at::zeros_like(left.select(1, 0))}, 1);
  forward = geo::normalize(forward);
  auto head = split_sparse(sequence.sparse, "head_forward_votes").rotations.select(1, 0);  // (T,3,3)
  auto local = at::matmul(head.transpose(1, 2), forward.unsqueeze(-1)).squeeze(-1);
  return local.sum(0);
}

at::Tensor heading_rotations(const at::Tensor& head_rotations, const at::Tensor& head_forward) {
  auto axis = head_forward.to(head_rotations.options()).view({3, 1});
  auto world = at::matmul(head_rotations, axis).squeeze(-1);  // (T,3)
  auto yaw = at::atan2(world.select(1, 1), world.select(1, 0));
  auto c = at::cos(yaw), s = at::sin(yaw), zero = at::zeros_like(yaw), one = at::ones_like(yaw);
  return at::stack({c, -s, zero, s, c, zero, zero, zero, one}, 1).view({-1, 3, 3});
}

at::Tensor knn_features(const at::Tensor& sparse, const at::Tensor& head_forward, const KnnOptions& options) {
  auto parts = split_sparse(sparse, "knn_features");
  const int64_t T = sparse.size(0);
  const auto& w = options.weights;
  auto heading = heading_rotations(parts.rotations.select(1, 0), head_forward);  // (T,3,3)
  auto head = parts.positions.select(1, 0);                                      // (T,3)
  auto relative = into_heading(heading, parts.positions.narrow(1, 1, 2) - head.unsqueeze(1));
  std::vector<at::Tensor> blocks = {
      w.position * relative.reshape({T, 6}), w.position * head.narrow(1, 2, 1),
      w.rotation * geo::matrix_to_6d(at::matmul(heading.transpose(1, 2).unsqueeze(1), parts.rotations))
                       .reshape({T, 18}),
      w.velocity * options.fps * into_heading(heading, parts.deltas).reshape({T, 9})};
  auto identity = geo::matrix_to_6d(at::eye(3, at::kDouble));
  blocks.push_back(w.spin * options.fps * (geo::matrix_to_6d(parts.changes) - identity).reshape({T, 18}));
  for (int64_t offset : options.past_offsets) {
    if (offset <= 0) fail("knn_features", "past offsets must be positive, got " + std::to_string(offset));
    auto index = (at::arange(T, at::kLong) - offset).clamp_min(0);
    auto past = parts.positions.index_select(0, index) - head.unsqueeze(1);
    blocks.push_back(w.past * into_heading(heading, past).reshape({T, 9}));
  }
  return at::cat(blocks, 1).to(at::kFloat).contiguous();
}

KnnBaseline::KnnBaseline(KnnOptions options, at::Tensor head_forward, const std::vector<at::Tensor>& sparse,
                         const std::vector<at::Tensor>& rotation_local, int64_t stride)
    : options_(std::move(options)), head_forward_(geo::normalize(head_forward.to(at::kDouble))) {
  if (sparse.size() != rotation_local.size())
    fail("KnnBaseline", std::to_string(sparse.size()) + " sparse inputs for " +
                            std::to_string(rotation_local.size()) + " rotation sequences");
  if (stride < 1) fail("KnnBaseline", "the stride must be positive, got " + std::to_string(stride));
  std::vector<at::Tensor> features, body, root;
  for (size_t i = 0; i < sparse.size(); ++i) {
    const std::string where = "KnnBaseline[sequence " + std::to_string(i) + "]";
    const int64_t T = sparse[i].size(0);
    if (rotation_local[i].dim() != 2 || rotation_local[i].size(0) != T ||
        rotation_local[i].size(1) != 6 * geo::smpl::kNumJoints)
      fail(where, "expected rotations (" + std::to_string(T) + ",132) beside its sparse input");
    // Features on every frame (the past offsets look back in the whole sequence), then the stride.
    auto kept = at::arange(0, T, stride, at::kLong);
    features.push_back(knn_features(sparse[i], head_forward_, options_).index_select(0, kept));
    auto rotations = rotation_local[i].to(at::kCPU, at::kDouble).index_select(0, kept);
    body.push_back(rotations.narrow(1, 6, 6 * (geo::smpl::kNumJoints - 1)));
    auto heading = heading_rotations(split_sparse(sparse[i], where).rotations.select(1, 0), head_forward_)
                       .index_select(0, kept);
    root.push_back(geo::matrix_to_6d(
        at::matmul(heading.transpose(1, 2), geo::sixd_to_matrix(rotations.narrow(1, 0, 6)))));
  }
  if (features.empty()) fail("KnnBaseline", "no training sequences");
  frames_ = 0;
  for (const auto& f : features) frames_ += f.size(0);
  const int64_t padded = (frames_ + kChunk - 1) / kChunk * kChunk;
  features.push_back(
      at::full({padded - frames_, features.front().size(1)}, kPadding, at::TensorOptions(at::kFloat)));
  features_ = at::cat(features, 0);
  scores_ = at::cat({-2 * features_.t(), features_.square().sum(1).unsqueeze(0)}, 0).contiguous();
  body_ = at::cat(body, 0).to(at::kFloat);
  root_ = at::cat(root, 0).to(at::kFloat);
  if (options_.k < 1 || options_.k > frames())
    fail("KnnBaseline", "k = " + std::to_string(options_.k) + " needs between 1 and " +
                            std::to_string(frames()) + " training frames");
}

at::Tensor KnnBaseline::predict(const at::Tensor& sparse) const {
  auto query = knn_features(sparse, head_forward_, options_);
  const int64_t T = query.size(0), k = options_.k, padded = scores_.size(1), chunks = padded / kChunk;
  if (T == 0) return at::zeros({0, 6 * geo::smpl::kNumJoints}, at::kFloat);
  // [q, 1] . [-2 x, |x|^2] = |q - x|^2 - |q|^2: the order of the training frames by distance.
  auto augmented = at::cat({query, at::ones({T, 1}, at::kFloat)}, 1);
  auto tile = at::empty({std::min(kQueryBlock, T) * kTile}, at::kFloat);
  auto minima = at::empty({std::min(kQueryBlock, T), chunks}, at::kFloat);
  std::vector<at::Tensor> indices, weights;
  for (int64_t start = 0; start < T; start += kQueryBlock) {
    const int64_t B = std::min(kQueryBlock, T - start);
    for (int64_t first = 0; first < padded; first += kTile) {
      const int64_t n = std::min(kTile, padded - first);
      auto s = tile.narrow(0, 0, B * n).view({B, n});
      at::mm_out(s, augmented.narrow(0, start, B), scores_.narrow(1, first, n));
      minima.narrow(0, 0, B)
          .narrow(1, first / kChunk, n / kChunk)
          .copy_(s.view({B, n / kChunk, kChunk}).amin(2));
    }
    // The k nearest lie in the k chunks with the smallest minima (each of those minima is a
    // frame at least as near as anything in the chunks left out), so the exact distances and
    // the top-k, slow over all N frames, are needed for k * kChunk of them.
    auto best_chunks = std::get<1>(minima.narrow(0, 0, B).topk(std::min(k, chunks), 1, false, false));
    auto candidates = (best_chunks.unsqueeze(-1) * kChunk + at::arange(kChunk, at::kLong)).view({B, -1});
    auto q = query.narrow(0, start, B).unsqueeze(1);
    auto squared = (features_.index_select(0, candidates.view(-1)).view({B, candidates.size(1), -1}) - q)
                       .square()
                       .sum(-1);
    auto [nearest, position] = squared.topk(k, 1, false, true);
    auto distance = nearest.sqrt();
    auto weight = options_.distance_weighted ? 1.0 / (distance + kDistanceFloor) : at::ones_like(distance);
    indices.push_back(candidates.gather(1, position));
    weights.push_back(weight / weight.sum(1, true));
  }
  auto index = at::cat(indices, 0).view(-1);        // (T*k)
  auto weight = at::cat(weights, 0).unsqueeze(-1);  // (T,k,1)
  auto mean = [&](const at::Tensor& values) {
    return (values.index_select(0, index).view({T, k, -1}) * weight).sum(1).to(at::kDouble);
  };
  auto body = geo::sixd_to_matrix(mean(body_).view({T, geo::smpl::kNumJoints - 1, 6}));
  auto heading =
      heading_rotations(split_sparse(sparse, "KnnBaseline::predict").rotations.select(1, 0), head_forward_);
  auto root = at::matmul(heading, geo::sixd_to_matrix(mean(root_))).unsqueeze(1);
  return geo::matrix_to_6d(at::cat({root, body}, 1)).reshape({T, -1}).to(at::kFloat);
}

}  // namespace sage::eval
