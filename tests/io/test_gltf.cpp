// The glTF writer read back by the test's own GLB parser and quaternion forward kinematics (an
// independent path): the structure glTF requires, the skin, and every joint of every frame where
// the project's FK puts it.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>

#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "io/gltf.h"
#include "sage/error.h"
#include "gltf_reader.h"
#include "test_util.h"

namespace {

using namespace sage::test;

struct Motion {
  sage::geo::Skeleton skeleton;
  at::Tensor rotations;  // (T,22,3,3)
  at::Tensor root;       // (T,3)
};

Motion make_motion(int64_t T) {
  // SMPL's tree with a plausible rest pose, y-up: legs down, arms out, head up.
  const double y[22] = {0.93, 0.84, 0.84, 1.04, 0.46, 0.46, 1.17, 0.06, 0.06, 1.22, 0.0,
                        0.0,  1.44, 1.35, 1.35, 1.53, 1.38, 1.38, 1.37, 1.37, 1.37, 1.37};
  const double x[22] = {0,     0.06, -0.06, 0,     0.1, -0.1, 0,     0.09, -0.09, 0,    0.11,
                        -0.11, 0,    0.08,  -0.08, 0,   0.18, -0.18, 0.44, -0.44, 0.69, -0.69};
  auto rest = at::zeros({22, 3}, at::kDouble);
  for (int j = 0; j < 22; ++j) rest[j][0] = x[j], rest[j][1] = y[j], rest[j][2] = 0.01 * j;
  Motion m;
  m.skeleton = sage::geo::smpl::skeleton_from_rest_joints(rest);
  auto t = at::arange(T, at::kDouble).view({T, 1, 1});
  auto aa = 0.8 * at::sin(0.7 * t + at::arange(66, at::kDouble).view({1, 22, 3}));
  m.rotations = sage::geo::axis_angle_to_matrix(aa);
  m.root = at::stack({0.1 * t.view({T}), 0.9 + 0.05 * at::cos(t.view({T})), -0.2 * t.view({T})}, 1);
  return m;
}

TEST(Gltf, ReadsBackAsTheBodyThatWasWritten) {
  sage::test::TempDir dir;
  const int64_t T = 9;
  Motion m = make_motion(T);
  const std::string path = dir.file("motion.glb");
  sage::io::write_glb(path, m.skeleton, m.rotations, m.root, 60.0);
  Glb glb = parse_glb(sage::test::read_bytes(path));
  const json& doc = glb.document;
  EXPECT_EQ(doc["asset"]["version"], "2.0");
  ASSERT_EQ(doc["nodes"].size(), 23u);  // 22 joints and the mesh's node

  // Names, hierarchy and rest translations are the skeleton's.
  std::vector<int> parent(22, -1);
  for (int j = 0; j < 22; ++j) {
    const json& node = doc["nodes"][j];
    EXPECT_EQ(node["name"], sage::geo::smpl::kJointNames[size_t(j)]);
    for (int c : node.value("children", std::vector<int>{})) parent[size_t(c)] = j;
    for (int k = 0; k < 3; ++k)
      EXPECT_NEAR(node["translation"][k].get<double>(), m.skeleton.offsets[j][k].item<double>(), 1e-12);
  }
  EXPECT_EQ(parent, m.skeleton.parents);

  // Every joint of every frame, by the reader's own FK, where the project's FK puts it.
  GlbMotion motion = glb_motion(glb, 22);
  ASSERT_EQ(motion.times.size(), size_t(T));
  EXPECT_NEAR(motion.times.back(), (T - 1) / 60.0, 1e-6);
  EXPECT_EQ(doc["animations"][0]["channels"].size(), 23u);  // 22 rotations, the root's translation
  auto expected =
      sage::geo::forward_kinematics(m.skeleton, m.rotations, m.root - m.skeleton.offsets[0].view({1, 3}))
          .positions;
  double worst = 0;
  for (int64_t t = 0; t < T; ++t)
    for (int j = 0; j < 22; ++j)
      for (int k = 0; k < 3; ++k)
        worst = std::max(worst, std::abs(motion.positions[size_t(t)][size_t(j)][size_t(k)] -
                                         expected[t][j][k].item<double>()));
  EXPECT_LT(worst, 1e-5);  // float32 keys; the requirement is 1 mm
}

TEST(Gltf, SkinBindsEveryVertexRigidlyToAJointAtItsRest) {
  sage::test::TempDir dir;
  Motion m = make_motion(2);
  const std::string path = dir.file("motion.glb");
  sage::io::write_glb(path, m.skeleton, m.rotations, m.root, 60.0);
  Glb glb = parse_glb(sage::test::read_bytes(path));
  const json& doc = glb.document;
  const json& skin = doc["skins"][0];
  ASSERT_EQ(skin["joints"].size(), 22u);
  const json& primitive = doc["meshes"][0]["primitives"][0];
  auto positions = read_accessor(glb, primitive["attributes"]["POSITION"]);
  auto joints = read_accessor(glb, primitive["attributes"]["JOINTS_0"]);
  auto weights = read_accessor(glb, primitive["attributes"]["WEIGHTS_0"]);
  auto indices = read_accessor(glb, primitive["indices"]);
  const size_t vertices = positions.size() / 3;
  ASSERT_GT(vertices, 100u);
  EXPECT_EQ(joints.size(), vertices * 4);
  for (size_t v = 0; v < vertices; ++v) {
    EXPECT_LT(joints[4 * v], 22);
    EXPECT_EQ(weights[4 * v], 1.0);
    EXPECT_EQ(weights[4 * v + 1] + weights[4 * v + 2] + weights[4 * v + 3], 0.0);
  }
  for (double i : indices) EXPECT_LT(i, double(vertices));
  EXPECT_EQ(indices.size() % 3, 0u);
  // POSITION carries its bounds, as glTF requires.
  const json& bounds = doc["accessors"][primitive["attributes"]["POSITION"].get<int>()];
  ASSERT_TRUE(bounds.contains("min") && bounds.contains("max"));
  // Inverse bind matrices undo each joint's rest position (rest rotations are the identity).
  auto binds = read_accessor(glb, skin["inverseBindMatrices"]);
  auto rest = m.skeleton.rest_positions();
  for (int j = 0; j < 22; ++j)
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(binds[size_t(16 * j + 12 + k)], -rest[j][k].item<double>(), 1e-6);
  // The mesh is a body at the skeleton's scale: its bounds span the rest joints.
  for (int k = 0; k < 2; ++k) {
    EXPECT_LE(bounds["min"][k].get<double>(), rest.select(1, k).min().item<double>() + 1e-6);
    EXPECT_GE(bounds["max"][k].get<double>(), rest.select(1, k).max().item<double>() - 0.05);
  }
}

TEST(Gltf, BadShapesFailNamingTheFile) {
  sage::test::TempDir dir;
  Motion m = make_motion(3);
  const std::string path = dir.file("x.glb");
  try {
    sage::io::write_glb(path, m.skeleton, m.rotations.narrow(1, 0, 5), m.root, 60.0);
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("x.glb"), std::string::npos) << e.what();
  }
  EXPECT_THROW(sage::io::write_glb(path, m.skeleton, m.rotations, m.root, 0.0), sage::Error);
  EXPECT_FALSE(std::filesystem::exists(path));
}

}  // namespace
