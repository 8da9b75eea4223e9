// SMPL's rest pose for the released networks (engine/body.h): the default body of imported
// models, bodies put in that rest, and a real AMASS motion's ground truth placed on the default
// body, checked against the motion-capture markers recorded with it.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "engine/body.h"
#include "engine/t_pose.h"
#include "format/npy_format.h"
#include "format/zip.h"
#include "portable_fixtures.h"

namespace en = sage::engine;

namespace {

using sage::test::rest_positions;
const auto lying_body = sage::test::lying_ik_body;

double degrees_below_horizontal(const en::Vec3& v) {
  return std::atan2(-v[1], std::hypot(v[0], v[2])) * 180 / en::kPi;
}

TEST(SmplRest, DefaultBodyStandsInSmplRest) {
  const en::Body body = en::default_smpl_rest_body();
  const en::Body again = en::in_smpl_rest(body);
  for (size_t j = 0; j < 22; ++j)
    for (size_t k = 0; k < 3; ++k) EXPECT_EQ(again.offsets[j][k], body.offsets[j][k]) << j;
  const auto p = rest_positions(body);
  for (int side = 0; side < 2; ++side) {
    const double left = side == 0 ? 1 : -1;
    // Mirror images of each other.
    for (int j : {1, 4, 7, 10, 13, 16, 18, 20}) {
      EXPECT_NEAR(body.offsets[size_t(j + side)][0], left * body.offsets[size_t(j)][0], 1e-12) << j;
      EXPECT_NEAR(body.offsets[size_t(j + side)][1], body.offsets[size_t(j)][1], 1e-12) << j;
    }
    EXPECT_LT(p[size_t(4 + side)][1], p[size_t(1 + side)][1] - 0.35);  // legs down
    EXPECT_LT(p[size_t(7 + side)][1], p[size_t(4 + side)][1] - 0.35);
    EXPECT_GT(left * (p[size_t(20 + side)][0] - p[size_t(16 + side)][0]), 0.45);  // arms out
    EXPECT_NEAR(p[size_t(20 + side)][1], p[size_t(16 + side)][1], 1e-9);
    EXPECT_NEAR(degrees_below_horizontal(body.offsets[size_t(10 + side)]), en::kRestFootPitchDegrees, 0.1);
  }
  // The documented bone lengths (engine/body.h), cm.
  auto length = [&](int j) { return 100 * en::norm(body.offsets[size_t(j)]); };
  EXPECT_NEAR(length(1), 11.1, 0.05);
  EXPECT_NEAR(length(4), 39.1, 0.05);
  EXPECT_NEAR(length(7), 41.0, 0.05);
  EXPECT_NEAR(length(10), 11.7, 0.05);
  EXPECT_NEAR(length(12), 16.4, 0.05);
  EXPECT_NEAR(length(18), 24.3, 0.05);
  EXPECT_NEAR(length(20), 22.3, 0.05);
  // Head joint above the toes: 1.37 m.
  EXPECT_NEAR(p[15][1] - p[10][1], 1.373, 0.002);
}

TEST(SmplRest, LyingBodyIsStoodUpWithItsBoneLengths) {
  const en::Body lying = lying_body();
  const en::Body rest = en::in_smpl_rest(lying);
  const en::TPose pose = en::t_pose(lying);
  const auto p = rest_positions(rest);
  EXPECT_EQ(rest.offsets[0], lying.offsets[0]);  // the root's rest position stays
  for (size_t j = 1; j < 22; ++j) {
    if (pose.folded[j] || pose.folded[size_t(lying.parents[j])]) continue;
    EXPECT_NEAR(en::norm(rest.offsets[j]), en::norm(lying.offsets[j]), 1e-9) << j;
  }
  for (int side = 0; side < 2; ++side) {
    EXPECT_NEAR(p[size_t(4 + side)][0], p[size_t(1 + side)][0], 1e-9);  // thigh straight down
    EXPECT_NEAR(p[size_t(4 + side)][2], p[size_t(1 + side)][2], 1e-9);
    EXPECT_NEAR(degrees_below_horizontal(rest.offsets[size_t(10 + side)]), en::kRestFootPitchDegrees, 1e-6);
    EXPECT_GT(rest.offsets[size_t(10 + side)][2], 0);  // toes forward
  }
  EXPECT_GT(p[15][1], p[0][1] + 0.3);  // head up
  // A body in SMPL's rest already stays as it is, even a few degrees off it.
  en::Body bent = en::default_smpl_rest_body();
  bent.offsets[4] = {0.05, -0.388, 0.0};
  const en::Body kept = en::in_smpl_rest(bent);
  EXPECT_EQ(kept.offsets[4], bent.offsets[4]);
}

// ../shared/reference/amass_sample.npz: poses (T,156) axis-angle, trans (T,3), and the markers
// (T,85,3) the motion was solved from, z-up metres. The subject sits on a chair, feet on the
// floor.
struct AmassSample {
  std::vector<double> poses, trans, markers;
  int64_t frames = 0, markers_per_frame = 0;
};

AmassSample read_amass_sample(const std::string& path) {
  sage::format::ZipReader zip(path);
  auto array = [&](const std::string& key) {
    return sage::format::parse_npy_array(zip.read(key + ".npy"), path + "[" + key + "]");
  };
  AmassSample s;
  const auto poses = array("poses"), trans = array("trans"), markers = array("marker_data");
  s.frames = poses.shape[0];
  s.markers_per_frame = markers.shape[1];
  s.poses = sage::format::npy_float64(poses, path);
  s.trans = sage::format::npy_float64(trans, path);
  s.markers = sage::format::npy_float64(markers, path);
  return s;
}

// World joints of frame t placed on `body` as AMASS places them: the root at trans +
// offsets[0], turned by its rotation.
std::array<en::Vec3, 22> amass_joints(const AmassSample& s, int64_t t, const en::Body& body) {
  std::array<en::Mat3, 22> global;
  std::array<en::Vec3, 22> position;
  for (size_t j = 0; j < 22; ++j) {
    const double* aa = &s.poses[size_t(t * 156) + 3 * j];
    const double angle = std::sqrt(aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2]);
    const en::Mat3 local =
        angle < 1e-12 ? en::kIdentity : en::axis_angle({aa[0] / angle, aa[1] / angle, aa[2] / angle}, angle);
    const int p = body.parents[j];
    if (p < 0) {
      global[j] = local;
      position[j] = en::add({s.trans[size_t(t * 3)], s.trans[size_t(t * 3 + 1)], s.trans[size_t(t * 3 + 2)]},
                            body.offsets[0]);
    } else {
      global[j] = en::mul(global[size_t(p)], local);
      position[j] = en::add(position[size_t(p)], en::rotate(global[size_t(p)], body.offsets[j]));
    }
  }
  return position;
}

// The marker's position (its index in marker_labels), or the middle of two.
en::Vec3 marker(const AmassSample& s, int64_t t, int a, int b = -1) {
  auto at = [&](int m) {
    const double* v = &s.markers[size_t((t * s.markers_per_frame + m) * 3)];
    return en::Vec3{v[0], v[1], v[2]};
  };
  return b < 0 ? at(a) : en::scale(en::add(at(a), at(b)), 0.5);
}

// Marker indices of the sample's labels.
constexpr int kLFHD = 0, kRBHD = 3, kLOWR = 12, kLIWR = 13, kROWR = 20, kRIWR = 21, kLKNE = 34, kLKNI = 35,
              kLANK = 37, kRKNE = 42, kRKNI = 43, kRANK = 45;

struct StanceErrors {
  double knee = 0, ankle = 0, wrist = 0, head = 0;  // worst distances to the markers (m)
  double lowest_toe = 1e9, highest_toe = -1e9;      // z (m)
  bool legs_cross = false;
};

StanceErrors stance_errors(const AmassSample& s, const en::Body& body) {
  StanceErrors e;
  for (int64_t t = 0; t < s.frames; t += 20) {
    const auto p = amass_joints(s, t, body);
    auto worst = [](double& into, const en::Vec3& a, const en::Vec3& b) {
      into = std::max(into, en::norm(en::sub(a, b)));
    };
    worst(e.knee, p[4], marker(s, t, kLKNE, kLKNI));
    worst(e.knee, p[5], marker(s, t, kRKNE, kRKNI));
    worst(e.ankle, p[7], marker(s, t, kLANK));
    worst(e.ankle, p[8], marker(s, t, kRANK));
    worst(e.wrist, p[20], marker(s, t, kLOWR, kLIWR));
    worst(e.wrist, p[21], marker(s, t, kROWR, kRIWR));
    worst(e.head, p[15], marker(s, t, kLFHD, kRBHD));
    for (int foot : {10, 11}) {
      e.lowest_toe = std::min(e.lowest_toe, p[size_t(foot)][2]);
      e.highest_toe = std::max(e.highest_toe, p[size_t(foot)][2]);
    }
    // The pelvis's left (its rest x) in the world: every left leg joint lies on that side.
    const en::Vec3 left = en::sub(p[1], p[2]);
    for (int j : {4, 7, 10}) e.legs_cross |= en::dot(en::sub(p[size_t(j)], p[size_t(j + 1)]), left) <= 0;
  }
  return e;
}

TEST(SmplRest, AmassGroundTruthOnTheDefaultBodyMeetsItsMarkers) {
  const std::string path = std::string(SAGE_SHARED_DIR) + "/reference/amass_sample.npz";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " not present";
  const AmassSample sample = read_amass_sample(path);
  ASSERT_EQ(sample.markers_per_frame, 85);
  const StanceErrors e = stance_errors(sample, en::default_smpl_rest_body());
  // Joints lie inside the limb the surface markers sit on (a knee's two markers straddle it;
  // an ankle or head marker sits on the bone, a head's 8-10 cm above the joint); the subject
  // is taller than the default body (1.37 m head over toes), so the arms fall short.
  EXPECT_LT(e.knee, 0.08);
  EXPECT_LT(e.ankle, 0.15);
  EXPECT_LT(e.wrist, 0.15);
  EXPECT_LT(e.head, 0.25);
  EXPECT_GT(e.lowest_toe, -0.03);  // feet on the floor: neither under it
  EXPECT_LT(e.highest_toe, 0.06);  // nor above
  EXPECT_FALSE(e.legs_cross);
  // The same rotations on a body of other rest frames (Bandai-Namco's, lying) land nowhere near.
  en::Body lying = lying_body();
  lying.offsets[0] = en::default_smpl_rest_body().offsets[0];
  const StanceErrors wrong = stance_errors(sample, lying);
  EXPECT_GT(wrong.knee, 0.2);
}

}  // namespace
