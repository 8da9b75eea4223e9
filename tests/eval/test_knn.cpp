#include <gtest/gtest.h>

#include <cmath>

#include "data/sequence.h"
#include "eval/knn_baseline.h"
#include "eval_fixtures.h"
#include "geometry/rotation.h"
#include "sage/error.h"
#include "tensor_test_util.h"

namespace sage::eval {
namespace {

using sage::test::max_abs_diff;

// The fixture body stands along y in the z-up world, so its head's x axis lies near the floor and
// gives a well-defined heading.
const at::Tensor kHeadForward = at::tensor({1.0, 0.0, 0.0}, at::kDouble);

data::PreparedSequence walking_sequence(int64_t T, int64_t seed) {
  auto skeleton = sage::test::smpl_like_skeleton();
  auto R = geo::axis_angle_to_matrix(sage::test::smooth_axis_angles(T + 1, 0.5, seed));
  auto t = at::arange(T + 1, at::kDouble).view({T + 1, 1}) / 60.0;
  auto trans = at::cat({0.5 * t, 0.2 * t, 0.0 * t}, 1);
  return data::build_sequence(R, trans, skeleton, 60.0, true);
}

// The same motion with the whole body turned by `turn` about z and moved by `shift`: the root's
// rotation turned, its position (trans + offsets[0]) turned and shifted.
data::PreparedSequence moved(const data::PreparedSequence& s, const at::Tensor& turn,
                             const at::Tensor& shift) {
  const int64_t T = s.num_frames();
  auto local = geo::sixd_to_matrix(s.rotation_local.to(at::kDouble).view({T, 22, 6})).clone();
  local.select(1, 0).copy_(at::matmul(turn, local.select(1, 0)));
  auto offset = s.skeleton.offsets[0].to(at::kDouble);
  auto root = at::matmul(s.trans.to(at::kDouble) + offset, turn.t()) + shift;
  return data::build_sequence(local, root - offset, s.skeleton, 60.0, false);
}

// A quarter turn and 3 m away. The rebuilt frame 0 has no predecessor (zero velocities).
data::PreparedSequence turned_and_moved(const data::PreparedSequence& s) {
  return moved(s, sage::test::rot_z(M_PI / 2), at::tensor({3.0, 0.0, 0.0}, at::kDouble));
}

TEST(KnnBaseline, FeaturesIgnoreWhereTheUserStandsAndFaces) {
  auto s = walking_sequence(60, 1);
  auto m = turned_and_moved(s);
  KnnOptions options;
  options.past_offsets = {5, 10};
  auto a = knn_features(s.sparse, kHeadForward, options), b = knn_features(m.sparse, kHeadForward, options);
  ASSERT_EQ(a.size(1), 52 + 18);
  // From frame 1: the rebuilt frame 0 has zero velocities.
  EXPECT_LT(max_abs_diff(a.narrow(0, 1, 59), b.narrow(0, 1, 59)), 1e-4);
  // Head height is kept as is: the body lifted 1 m changes the feature.
  auto lifted = moved(s, at::eye(3, at::kDouble), at::tensor({0.0, 0.0, 1.0}, at::kDouble));
  EXPECT_GT(max_abs_diff(a, knn_features(lifted.sparse, kHeadForward, options)), 0.5);
}

TEST(KnnBaseline, NearestFrameGivesItsPoseBackTurnedWithTheQuery) {
  auto s = walking_sequence(80, 2);
  auto m = turned_and_moved(s);
  KnnOptions options;
  options.k = 1;
  options.past_offsets = {5};
  KnnBaseline baseline(options, kHeadForward, {s.sparse}, {s.rotation_local});
  auto predicted = baseline.predict(m.sparse);
  ASSERT_EQ(predicted.sizes(), (at::IntArrayRef{80, 132}));
  auto frames = at::arange(1, 80, at::kLong);
  EXPECT_LT(max_abs_diff(predicted.index_select(0, frames).narrow(1, 6, 126),
                         s.rotation_local.index_select(0, frames).narrow(1, 6, 126)),
            1e-5);
  // The root is the training frame's, turned by the query's heading.
  EXPECT_LT(max_abs_diff(predicted.index_select(0, frames).narrow(1, 0, 6),
                         m.rotation_local.index_select(0, frames).narrow(1, 0, 6)),
            1e-5);
}

TEST(KnnBaseline, TwoNeighboursAverageTheirPoses) {
  auto s = walking_sequence(40, 3);
  auto other = walking_sequence(40, 4).rotation_local;
  KnnOptions options;
  options.k = 2;
  options.distance_weighted = false;
  // Two training sequences with the same tracked points and different bodies: both frames t are
  // at distance 0 from query frame t.
  KnnBaseline baseline(options, kHeadForward, {s.sparse, s.sparse}, {s.rotation_local, other});
  auto predicted = baseline.predict(s.sparse);
  auto mean = 0.5 * (s.rotation_local.to(at::kDouble) + other.to(at::kDouble));
  auto expected = geo::matrix_to_6d(geo::sixd_to_matrix(mean.view({40, 22, 6}))).view({40, 132});
  EXPECT_LT(max_abs_diff(predicted, expected), 1e-5);
  EXPECT_GT(max_abs_diff(predicted, s.rotation_local), 0.05);
}

TEST(KnnBaseline, FailsWithFewerTrainingFramesThanNeighbours) {
  auto s = walking_sequence(10, 5);
  KnnOptions options;
  options.k = 8;
  EXPECT_THROW(KnnBaseline(options, kHeadForward, {s.sparse}, {s.rotation_local}, 2), sage::Error);
}

}  // namespace
}  // namespace sage::eval
