// The spine bend and the crouch (data/augment.h) on an upright hand-built body with known answers;
// the mirror image, time reversal and speed change on a moving, lopsided one.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "data/augment.h"
#include "data/features.h"
#include "data/sequence.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"
#include "lying_body.h"
#include "tensor_test_util.h"

namespace {

using namespace sage;

// An upright body, z up, whose left hip lies at -x of its right: it faces +y (left x up).
// Spine1-3, neck and head stack on the pelvis 0.1 m apart.
geo::Skeleton upright_body() {
  auto rest = at::zeros({22, 3}, at::kDouble);
  auto put = [&](int j, double x, double y, double z) { rest[j] = at::tensor({x, y, z}, at::kDouble); };
  put(0, 0, 0, 1.0);
  put(1, -0.1, 0, 0.9), put(2, 0.1, 0, 0.9);
  put(3, 0, 0, 1.1), put(6, 0, 0, 1.2), put(9, 0, 0, 1.3), put(12, 0, 0, 1.4), put(15, 0, 0, 1.5);
  put(4, -0.1, 0, 0.5), put(5, 0.1, 0, 0.5), put(7, -0.1, 0, 0.1), put(8, 0.1, 0, 0.1);
  put(10, -0.1, 0.1, 0.0), put(11, 0.1, 0.1, 0.0);
  put(13, -0.1, 0, 1.35), put(14, 0.1, 0, 1.35), put(16, -0.2, 0, 1.35), put(17, 0.2, 0, 1.35);
  put(18, -0.45, 0, 1.35), put(19, 0.45, 0, 1.35), put(20, -0.7, 0, 1.35), put(21, 0.7, 0, 1.35);
  return geo::smpl::skeleton_from_rest_joints(rest);
}

using sage::test::elementary;
using sage::test::rot_z;

// T frames standing still, the whole body turned by `yaw` about z, at `offset`.
data::PreparedSequence standing(int T, double yaw) {
  auto local = at::eye(3, at::kDouble).repeat({T, 22, 1, 1});
  local.select(1, 0).copy_(rot_z(yaw).expand({T, 3, 3}));
  auto trans = at::tensor({0.5, -2.0, 0.0}, at::kDouble).repeat({T, 1});
  return data::build_sequence(local, trans, upright_body(), 60.0, false);
}

at::Tensor head_rotations(const data::PreparedSequence& s) {
  return s.head_transform.narrow(1, 0, 3).narrow(2, 0, 3).to(at::kDouble);
}

TEST(SpineBend, BendsForwardAboutTheHipAxisWhateverTheHeading) {
  for (double yaw : {0.0, 1.2, -2.5}) {
    auto seq = standing(4, yaw);
    data::SpineBend bend;
    bend.spine_degrees = 30;
    auto bent = data::bend_spine(seq, bend);
    ASSERT_EQ(bent.num_frames(), 4);
    const auto forward = at::tensor({-std::sin(yaw), std::cos(yaw), 0.0}, at::kDouble);
    auto moved = (bent.joints_world - seq.joints_world).to(at::kDouble);
    // Spine1 is at the pelvis + 0.1 m; the head 0.4 m above spine1's rest pivot: each spine joint
    // turns 10 degrees, so the head moves forward by 0.1 sin 10 + 0.1 sin 20 + 0.2 sin 30.
    const double pi = M_PI;
    const double expected = 0.1 * std::sin(pi / 18) + 0.1 * std::sin(pi / 9) + 0.2 * std::sin(pi / 6);
    EXPECT_NEAR(moved[2][15].dot(forward).item<double>(), expected, 1e-6) << "yaw " << yaw;
    EXPECT_NEAR(moved[2][15][2].item<double>(),
                0.1 * (std::cos(pi / 18) - 1) + 0.1 * (std::cos(pi / 9) - 1) + 0.2 * (std::cos(pi / 6) - 1),
                1e-6);
    // Sideways nothing moves; below the spine nothing moves at all.
    const auto across = at::tensor({std::cos(yaw), std::sin(yaw), 0.0}, at::kDouble);
    EXPECT_NEAR(moved[2][15].dot(across).item<double>(), 0.0, 1e-6);
    for (int j : {0, 1, 2, 4, 5, 7, 8, 10, 11})
      EXPECT_LT(moved[2][j].abs().max().item<double>(), 1e-6) << "joint " << j;
    // The head turned forward with the chest: 30 degrees about the hip axis.
    auto turn = at::matmul(head_rotations(bent)[2], head_rotations(seq)[2].transpose(0, 1));
    EXPECT_NEAR(geo::matrix_to_axis_angle(turn).norm().item<double>(), pi / 6, 1e-6);
    // The sparse input follows the bent body: head position and rotation.
    EXPECT_TRUE(at::allclose(bent.sparse.narrow(1, 36, 3).to(at::kDouble),
                             bent.joints_world.select(1, 15).to(at::kDouble), 1e-5, 1e-6));
  }
}

TEST(SpineBend, TheNeckBendsOnTopAndTheHeadCanKeepTheGaze) {
  auto seq = standing(3, 0.7);
  const auto forward = at::tensor({-std::sin(0.7), std::cos(0.7), 0.0}, at::kDouble);
  data::SpineBend bend;
  bend.spine_degrees = 15;
  bend.neck_degrees = 9;
  bend.head_share = 1;
  auto bent = data::bend_spine(seq, bend);
  EXPECT_TRUE(at::allclose(head_rotations(bent), head_rotations(seq), 1e-5, 1e-6));
  // The neck-to-head bone (0.1 m) leans 15 + 9 degrees forward; the neck itself 15.
  auto lean = [&](const data::PreparedSequence& s) {
    auto bone = (s.joints_world[1][15] - s.joints_world[1][12]).to(at::kDouble);
    return std::atan2(bone.dot(forward).item<double>(), bone[2].item<double>()) * 180 / M_PI;
  };
  EXPECT_NEAR(lean(bent), 24.0, 1e-4);
  // Half a share turns the head half way back.
  bend.head_share = 0.5;
  auto half = data::bend_spine(seq, bend);
  auto turn = at::matmul(head_rotations(half)[1], head_rotations(seq)[1].transpose(0, 1));
  EXPECT_NEAR(geo::matrix_to_axis_angle(turn).norm().item<double>(), 12 * M_PI / 180, 1e-5);
  EXPECT_NEAR(lean(half), 24.0, 1e-4);
  // The arms hang on the chest: they move with it whatever the head does.
  EXPECT_GT((bent.joints_world[1][20] - seq.joints_world[1][20]).norm().item<double>(), 0.02);
}

TEST(SpineBend, NoBendChangesNothingAndBadBendsAreRefused) {
  auto seq = standing(3, 0.3);
  auto same = data::bend_spine(seq, data::SpineBend{});
  EXPECT_TRUE(at::allclose(same.rotation_local, seq.rotation_local, 1e-6, 1e-6));
  EXPECT_TRUE(at::allclose(same.sparse, seq.sparse, 1e-6, 1e-6));
  try {
    data::bend_spine(seq, data::SpineBend{120, 0, 0});
    FAIL() << "a 120 degree bend was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("at most 90 degrees"), std::string::npos) << e.what();
  }
  try {
    data::bend_spine(seq, data::SpineBend{20, 0, 1.5});
    FAIL() << "a head share of 1.5 was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("head share in [0, 1]"), std::string::npos) << e.what();
  }
}

// Global rotations (T,22,3,3) of a prepared sequence, by FK of its stored local rotations.
at::Tensor global_rotations(const data::PreparedSequence& s) {
  const int64_t T = s.num_frames();
  auto local = geo::sixd_to_matrix(s.rotation_local.to(at::kDouble).reshape({T, 22, 6}));
  return geo::forward_kinematics(s.skeleton, local, s.trans.to(at::kDouble)).global_rotations;
}

TEST(Crouch, TheBodySinksOnBentKneesAndTheFeetStay) {
  for (double yaw : {0.0, 1.2, -2.5}) {
    auto seq = standing(3, yaw);
    auto low = data::crouch(seq, 0.05);
    ASSERT_EQ(low.num_frames(), 3);
    auto moved = (low.joints_world - seq.joints_world).to(at::kDouble);
    // Ankles and toes stay, and so do the ankles' global rotations.
    for (int j : {7, 8, 10, 11}) EXPECT_LT(moved[1][j].abs().max().item<double>(), 1e-6) << "joint " << j;
    auto turn =
        at::matmul(global_rotations(low).select(1, 7), global_rotations(seq).select(1, 7).transpose(1, 2));
    EXPECT_LT((turn - at::eye(3, at::kDouble)).abs().max().item<double>(), 1e-6);
    // Everything above the legs sinks 5 cm, unturned.
    const auto down = at::tensor({0.0, 0.0, -0.05}, at::kDouble);
    for (int j : {0, 1, 2, 3, 6, 9, 12, 15, 16, 20, 21})
      EXPECT_LT((moved[1][j] - down).abs().max().item<double>(), 1e-6) << "joint " << j;
    EXPECT_TRUE(at::allclose(head_rotations(low), head_rotations(seq), 1e-5, 1e-6));
    // Each knee folds forward: thigh and shank 0.4 m over a hip-to-ankle span of 0.75 m put it
    // sqrt(0.4^2 - 0.375^2) ahead of that line, 0.375 m below the hip.
    const auto forward = at::tensor({-std::sin(yaw), std::cos(yaw), 0.0}, at::kDouble);
    for (int knee : {4, 5}) {
      EXPECT_NEAR(moved[1][knee].dot(forward).item<double>(), std::sqrt(0.16 - 0.375 * 0.375), 1e-6);
      EXPECT_NEAR(moved[1][knee][2].item<double>(), -0.025, 1e-6);
    }
    // The sparse input is the crouched body's.
    EXPECT_TRUE(at::allclose(low.sparse.narrow(1, 36, 3).to(at::kDouble),
                             low.joints_world.select(1, 15).to(at::kDouble), 1e-5, 1e-6));
  }
}

TEST(Crouch, AnOverstretchedKneeStillFoldsForward) {
  // The left knee 2 degrees behind the hip-ankle line (thigh back, shank forward, foot level).
  auto seq = standing(2, 0.0);
  auto local = geo::sixd_to_matrix(seq.rotation_local.to(at::kDouble).reshape({2, 22, 6}));
  local.select(1, 1).copy_(elementary('X', -2).expand({2, 3, 3}));
  local.select(1, 4).copy_(elementary('X', 4).expand({2, 3, 3}));
  local.select(1, 7).copy_(elementary('X', -2).expand({2, 3, 3}));
  seq = data::build_sequence(local, seq.trans.to(at::kDouble), seq.skeleton, 60.0, false);
  auto knee_ahead_of_hip = [](const data::PreparedSequence& s) {  // forward is +y
    return (s.joints_world[0][4][1] - s.joints_world[0][1][1]).item<double>();
  };
  ASSERT_LT(knee_ahead_of_hip(seq), -0.01);
  auto low = data::crouch(seq, 0.05);
  EXPECT_GT(knee_ahead_of_hip(low), 0.1);
  EXPECT_LT((low.joints_world[0][7] - seq.joints_world[0][7]).abs().max().item<double>(), 1e-6);
}

TEST(Crouch, NoCrouchChangesNothingAndBadOnesAreRefused) {
  auto seq = standing(3, 0.3);
  auto same = data::crouch(seq, 0.0);
  EXPECT_TRUE(at::allclose(same.rotation_local, seq.rotation_local, 1e-6, 1e-6));
  EXPECT_TRUE(at::allclose(same.sparse, seq.sparse, 1e-6, 1e-6));
  for (double bad : {-0.01, 0.6, std::nan("")}) {
    try {
      data::crouch(seq, bad);
      FAIL() << "a crouch of " << bad << " m was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("crouch: expected a crouch of 0 to 0.5 m"), std::string::npos)
          << e.what();
    }
  }
}

// The body of the Bandai-Namco data: its rest pose lies flat, every bone along its joint's local
// x, so its rest frames are not the world's (tests/support/lying_body.h).
geo::Skeleton lying_body() {
  geo::Skeleton body = upright_body();
  std::vector<double> flat;
  for (const auto& o : test::kLyingBodyOffsets) flat.insert(flat.end(), o.begin(), o.end());
  body.offsets = at::tensor(flat, at::kDouble).view({22, 3});
  return body;
}

// `body` moving through T frames: every joint turns smoothly about an axis of its own and the
// root walks a curve while it turns left (yaw 0.03 rad per frame). With `drop_first_frame` its
// first frame has true velocities, as a prepared sequence's has. The default body is lopsided
// (left forearm 5 cm longer and the right foot 2 cm further out than their partners).
geo::Skeleton lopsided_body() {
  geo::Skeleton body = upright_body();
  body.offsets = body.offsets.to(at::kDouble).clone();
  body.offsets[20][0] -= 0.05;  // the left wrist, further along -x (the left)
  body.offsets[11][0] += 0.02;  // the right foot, further along +x (the right)
  return body;
}

data::PreparedSequence moving(int T, bool drop_first_frame, const geo::Skeleton& body = lopsided_body()) {
  const int64_t n = T + (drop_first_frame ? 1 : 0);
  auto t = at::arange(n, at::kDouble).view({n, 1, 1});
  auto which = at::arange(66, at::kDouble).view({1, 22, 3});
  auto aa = 0.3 * at::sin(0.07 * t * (1 + 0.1 * which) + which);
  aa.select(1, 0).select(1, 2).copy_(0.03 * t.view({n}));
  auto frames = t.view({n});
  auto trans =
      at::stack({0.02 * frames, 0.1 * at::sin(0.05 * frames), 0.9 + 0.01 * at::cos(0.2 * frames)}, 1);
  return data::build_sequence(geo::axis_angle_to_matrix(aa), trans, body, 60.0, drop_first_frame);
}

double max_diff(const at::Tensor& a, const at::Tensor& b) {
  if (a.sizes() != b.sizes()) return INFINITY;
  return (a.to(at::kDouble) - b.to(at::kDouble)).abs().max().item<double>();
}

constexpr int kPartner[22] = {0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20};
const auto kReflect = at::diag(at::tensor({-1.0, 1.0, 1.0}, at::kDouble));  // x -> -x

// The mirror image of a sparse input (T,54), worked out on the file layout: each rotation
// becomes M R M, whose columns are -M c0 and M c1 (M = diag(-1, 1, 1)), so its 6D [c0 | c1]
// flips signs (+,-,-,-,+,+); each position or position change flips x; the wrists swap.
at::Tensor mirrored_sparse(const at::Tensor& sparse) {
  auto out = sparse.to(at::kDouble).clone();
  const auto rotation_signs = at::tensor({1.0, -1.0, -1.0, -1.0, 1.0, 1.0}, at::kDouble);
  const auto position_signs = at::tensor({-1.0, 1.0, 1.0}, at::kDouble);
  const int64_t swapped[3] = {0, 2, 1};  // head, then the other wrist in each wrist's slot
  for (int slot = 0; slot < 3; ++slot) {
    const int64_t from = swapped[slot];
    for (int64_t base : {0, 18})  // rot, drot
      out.narrow(1, base + 6 * slot, 6)
          .copy_(sparse.narrow(1, base + 6 * from, 6).to(at::kDouble) * rotation_signs);
    for (int64_t base : {36, 45})  // p, dp
      out.narrow(1, base + 3 * slot, 3)
          .copy_(sparse.narrow(1, base + 3 * from, 3).to(at::kDouble) * position_signs);
  }
  return out;
}

// Prepared sequences store float32: a copy made and undone agrees to its rounding.
constexpr double kFloatTolerance = 2e-6;

TEST(Mirror, MirroringTwiceGivesTheSequenceBack) {
  const geo::Skeleton lopsided = lopsided_body(), lying = lying_body();
  for (const geo::Skeleton* b : {&lopsided, &lying}) {
    const geo::Skeleton& body = *b;
    const auto seq = moving(12, true, body);
    const auto once = data::mirror(seq);
    ASSERT_EQ(once.num_frames(), 12);
    EXPECT_GT(max_diff(once.joints_world, seq.joints_world), 0.1);
    // The body is the recorded one, lopsided or not: its rotations stay in its rest frames.
    EXPECT_TRUE(at::equal(once.skeleton.offsets, seq.skeleton.offsets));
    const auto twice = data::mirror(once);
    // The lying body has a zero-length bone (spine2), whose rotation the T-pose moves into its
    // parent's (geometry/t_pose.h): the pair comes back as one, the same motion.
    if (&body != &lying) {
      EXPECT_LT(max_diff(twice.rotation_local, seq.rotation_local), kFloatTolerance);
    }
    EXPECT_LT(max_diff(twice.trans, seq.trans), kFloatTolerance);
    EXPECT_LT(max_diff(twice.joints_world, seq.joints_world), kFloatTolerance);
    EXPECT_EQ(twice.skeleton.parents, seq.skeleton.parents);
    EXPECT_EQ(twice.skeleton.names, seq.skeleton.names);
  }
}

TEST(Mirror, LeftAndRightSwapThroughTheReflection) {
  // On a symmetric body whose rest frames are the world's (upright) and on one whose are not
  // (lying, as the data's): every joint stands where its partner's reflection does, the left
  // wrist where the right wrist's reflection is, and so on.
  for (const auto& body : {upright_body(), lying_body()}) {
    const auto seq = moving(12, false, body);
    const auto mirrored = data::mirror(seq);
    auto reflected = at::matmul(seq.joints_world.to(at::kDouble), kReflect);
    for (int j = 0; j < 22; ++j)
      EXPECT_LT(max_diff(mirrored.joints_world.select(1, j), reflected.select(1, kPartner[j])), 1e-5)
          << "joint " << j;
  }
  const auto seq = moving(12, false, upright_body());
  const auto mirrored = data::mirror(seq);
  EXPECT_GT(max_diff(mirrored.joints_world.select(1, 20), seq.joints_world.select(1, 20)), 0.5);
  // The root turned left by 0.03 rad a frame; mirrored it turns right as fast.
  auto root = geo::sixd_to_matrix(mirrored.rotation_local.to(at::kDouble).narrow(1, 0, 6));
  auto recorded_root = geo::sixd_to_matrix(seq.rotation_local.to(at::kDouble).narrow(1, 0, 6));
  auto yaw_step = [](const at::Tensor& R) {  // heading change of the root's y axis, frame 0 to 11
    auto a = R[0].select(1, 1), b = R[11].select(1, 1);
    return std::atan2(a[0].item<double>() * b[1].item<double>() - a[1].item<double>() * b[0].item<double>(),
                      a[0].item<double>() * b[0].item<double>() + a[1].item<double>() * b[1].item<double>());
  };
  EXPECT_GT(yaw_step(recorded_root), 0.2);
  EXPECT_NEAR(yaw_step(root), -yaw_step(recorded_root), 1e-6);
}

TEST(Mirror, TheSparseInputIsTheMirrorImageOfTheRecordedOne) {
  const auto seq = moving(12, false, upright_body());
  const auto mirrored = data::mirror(seq);
  EXPECT_LT(max_diff(mirrored.sparse, mirrored_sparse(seq.sparse)), 1e-5);
  EXPECT_GT(max_diff(mirrored.sparse, seq.sparse), 0.1);
  // On the lying body the positions still reflect (the rotations' 6D differ with the rest frames).
  const auto lying = moving(12, false, lying_body());
  const auto lying_mirrored = data::mirror(lying);
  for (int64_t base : {36, 45})
    EXPECT_LT(
        max_diff(lying_mirrored.sparse.narrow(1, base, 9), mirrored_sparse(lying.sparse).narrow(1, base, 9)),
        1e-5);
}

TEST(ReverseTime, TheLastFrameComesFirstAndTheVelocitiesTurnAround) {
  const int T = 10;
  const auto seq = moving(T, true);
  const auto reversed = data::reverse_time(seq);
  ASSERT_EQ(reversed.num_frames(), T);
  auto flipped = [](const at::Tensor& x) { return x.flip({0}); };
  EXPECT_LT(max_diff(reversed.rotation_local, flipped(seq.rotation_local)), kFloatTolerance);
  EXPECT_LT(max_diff(reversed.trans, flipped(seq.trans)), kFloatTolerance);
  EXPECT_LT(max_diff(reversed.joints_world[0], seq.joints_world[T - 1]), kFloatTolerance);
  EXPECT_LT(max_diff(reversed.joints_world, flipped(seq.joints_world)), kFloatTolerance);
  // Rotations and positions of the sparse input: frame t is the recorded frame T-1-t.
  for (int64_t base : {0, 36})
    EXPECT_LT(max_diff(reversed.sparse.narrow(1, base, base == 0 ? 18 : 9),
                       flipped(seq.sparse.narrow(1, base, base == 0 ? 18 : 9))),
              kFloatTolerance);
  // Velocities, t >= 1: the position change is the recorded one at T-t negated, the rotation
  // change the recorded one at T-t transposed.
  auto later = [&](const at::Tensor& x) { return x.narrow(0, 1, T - 1); };
  auto recorded_later = [&](const at::Tensor& x) { return flipped(x.narrow(0, 1, T - 1)); };
  EXPECT_LT(max_diff(later(reversed.sparse.narrow(1, 45, 9)), -recorded_later(seq.sparse.narrow(1, 45, 9))),
            1e-6);
  auto drot = [](const at::Tensor& s) {
    return geo::sixd_to_matrix(s.narrow(1, 18, 18).to(at::kDouble).reshape({-1, 3, 6}));
  };
  EXPECT_LT(max_diff(later(drot(reversed.sparse)), recorded_later(drot(seq.sparse)).transpose(2, 3)), 1e-5);
  // Frame 0 has no predecessor.
  EXPECT_LT(max_diff(reversed.sparse[0].narrow(0, 45, 9), at::zeros({9})), 1e-12);
  EXPECT_LT(max_diff(drot(reversed.sparse)[0], at::eye(3, at::kDouble).expand({3, 3, 3})), 1e-6);
}

TEST(ReverseTime, ReversingTwiceGivesBackAllButTheFirstFramesVelocities) {
  const int T = 10;
  const auto seq = moving(T, true);  // its frame 0 has true velocities
  const auto twice = data::reverse_time(data::reverse_time(seq));
  ASSERT_EQ(twice.num_frames(), T);
  EXPECT_LT(max_diff(twice.rotation_local, seq.rotation_local), kFloatTolerance);
  EXPECT_LT(max_diff(twice.trans, seq.trans), kFloatTolerance);
  EXPECT_LT(max_diff(twice.joints_world, seq.joints_world), kFloatTolerance);
  EXPECT_LT(max_diff(twice.head_transform, seq.head_transform), kFloatTolerance);
  EXPECT_LT(max_diff(twice.pose_body, seq.pose_body), 1e-5);
  // The sparse input: rotations and positions on every frame, velocities from frame 1 on.
  EXPECT_LT(max_diff(twice.sparse.narrow(1, 0, 18), seq.sparse.narrow(1, 0, 18)), kFloatTolerance);
  EXPECT_LT(max_diff(twice.sparse.narrow(1, 36, 9), seq.sparse.narrow(1, 36, 9)), kFloatTolerance);
  EXPECT_LT(max_diff(twice.sparse.narrow(0, 1, T - 1), seq.sparse.narrow(0, 1, T - 1)), 1e-5);
  // Frame 0's velocities are the identity and zero where the recording's were not.
  const auto no_change = at::tensor({1.0, 0.0, 0.0, 0.0, 1.0, 0.0}, at::kDouble).repeat({3});
  EXPECT_LT(max_diff(twice.sparse[0].narrow(0, 18, 18), no_change), 1e-6);
  EXPECT_LT(max_diff(twice.sparse[0].narrow(0, 45, 9), at::zeros({9})), 1e-12);
  EXPECT_GT(max_diff(seq.sparse[0].narrow(0, 45, 9), at::zeros({9})), 1e-3);
}

// Local rotations (T,22,3,3) of a prepared sequence.
at::Tensor local_matrices(const data::PreparedSequence& s) {
  return geo::sixd_to_matrix(s.rotation_local.to(at::kDouble).reshape({s.num_frames(), 22, 6}));
}

TEST(ChangeSpeed, OneIsTheSequenceItself) {
  const auto seq = moving(9, false);
  const auto same = data::change_speed(seq, 1.0);
  ASSERT_EQ(same.num_frames(), 9);
  EXPECT_LT(max_diff(same.rotation_local, seq.rotation_local), kFloatTolerance);
  EXPECT_LT(max_diff(same.trans, seq.trans), kFloatTolerance);
  EXPECT_LT(max_diff(same.sparse, seq.sparse), 1e-5);
}

TEST(ChangeSpeed, TwiceAsFastKeepsEveryOtherFrame) {
  for (int T : {21, 20}) {
    const auto seq = moving(T, false);
    const auto fast = data::change_speed(seq, 2.0);
    ASSERT_EQ(fast.num_frames(), (T - 1) / 2 + 1) << T << " frames";
    const auto every_other = at::arange(0, T, 2, at::kLong);
    EXPECT_LT(max_diff(fast.rotation_local, seq.rotation_local.index_select(0, every_other)),
              kFloatTolerance);
    EXPECT_LT(max_diff(fast.trans, seq.trans.index_select(0, every_other)), kFloatTolerance);
    EXPECT_LT(max_diff(fast.joints_world, seq.joints_world.index_select(0, every_other)), kFloatTolerance);
    // The sparse input's position changes span two recorded frames.
    auto p = seq.sparse.narrow(1, 36, 9).index_select(0, every_other);
    EXPECT_LT(max_diff(fast.sparse.narrow(1, 45, 9).narrow(0, 1, fast.num_frames() - 1),
                       p.narrow(0, 1, fast.num_frames() - 1) - p.narrow(0, 0, fast.num_frames() - 1)),
              1e-6);
  }
}

TEST(ChangeSpeed, BetweenFramesTheMotionIsInterpolated) {
  const auto seq = moving(21, false);
  const auto local = local_matrices(seq);
  const auto trans = seq.trans.to(at::kDouble);
  // Half way between recorded frames a and a+1: the translation's mean and each rotation turned
  // half of the way to the next, R_a exp(log(R_a^T R_{a+1}) / 2).
  auto half_way = [&](int64_t a) {
    auto step = geo::matrix_to_axis_angle(at::matmul(local[a].transpose(1, 2), local[a + 1]));
    return at::matmul(local[a], geo::axis_angle_to_matrix(step * 0.5));
  };
  const auto faster = data::change_speed(seq, 1.5);
  ASSERT_EQ(faster.num_frames(), 14);                                     // floor(20 / 1.5) + 1
  EXPECT_LT(max_diff(faster.trans[1], (trans[1] + trans[2]) / 2), 1e-6);  // recorded frame 1.5
  EXPECT_LT(max_diff(local_matrices(faster)[1], half_way(1)), 1e-6);
  EXPECT_LT(max_diff(faster.rotation_local[2], seq.rotation_local[3]), kFloatTolerance);  // frame 3
  EXPECT_LT(max_diff(faster.trans[13], (trans[19] + trans[20]) / 2), 1e-6);               // frame 19.5
  EXPECT_GT(max_diff(local_matrices(faster)[1], local[1]), 1e-3);
  const auto slower = data::change_speed(seq, 0.5);
  ASSERT_EQ(slower.num_frames(), 41);
  EXPECT_LT(max_diff(local_matrices(slower)[7], half_way(3)), 1e-6);  // recorded frame 3.5
  EXPECT_LT(max_diff(slower.rotation_local[8], seq.rotation_local[4]), kFloatTolerance);
  EXPECT_EQ(data::change_speed(moving(20, false), 1.5).num_frames(), 13);  // floor(19 / 1.5) + 1
}

TEST(ChangeSpeed, FactorsOutsideHalfToDoubleAreRefused) {
  const auto seq = moving(5, false);
  for (double bad : {0.4, 2.5, 0.0, -1.0, std::nan("")}) {
    try {
      data::change_speed(seq, bad);
      FAIL() << "a speed factor of " << bad << " was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("change_speed: expected a speed factor in [0.5, 2]"),
                std::string::npos)
          << e.what();
    }
  }
}

}  // namespace
