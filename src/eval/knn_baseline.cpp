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

constexpr int64_t kMaxDistanceEntries = int64_t(64) << 20;  // 256 MB of float32 distances
constexpr double kDistanceFloor = 1e-3;                     // of the 1/distance weights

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
  features_ = at::cat(features, 0);
  squared_norms_ = features_.square().sum(1);
  body_ = at::cat(body, 0).to(at::kFloat);
  root_ = at::cat(root, 0).to(at::kFloat);
  if (options_.k < 1 || options_.k > frames())
    fail("KnnBaseline", "k = " + std::to_string(options_.k) + " needs between 1 and " +
                            std::to_string(frames()) + " training frames");
}

at::Tensor KnnBaseline::predict(const at::Tensor& sparse) const {
  auto query = knn_features(sparse, head_forward_, options_);
  const int64_t T = query.size(0), N = frames(), k = options_.k;
  if (T == 0) return at::zeros({0, 6 * geo::smpl::kNumJoints}, at::kFloat);
  const int64_t block = std::max<int64_t>(1, kMaxDistanceEntries / N);
  std::vector<at::Tensor> indices, weights;
  for (int64_t start = 0; start < T; start += block) {
    auto q = query.narrow(0, start, std::min(block, T - start));
    // |q - x|^2 = |q|^2 + |x|^2 - 2 q.x; the clamp takes rounding below zero back to it.
    auto squared = at::addmm(squared_norms_.unsqueeze(0), q, features_.t(), 1, -2)
                       .add_(q.square().sum(1, true))
                       .clamp_min_(0);
    auto [distance, index] = squared.topk(k, 1, /*largest=*/false, /*sorted=*/true);
    auto weight =
        options_.distance_weighted ? 1.0 / (distance.sqrt() + kDistanceFloor) : at::ones_like(distance);
    indices.push_back(index);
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
