#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>

#include "data/bvh_retarget.h"
#include "data/sequence.h"
#include "engine/body.h"
#include "eval/evaluate.h"
#include "eval/export.h"
#include "eval/metrics.h"
#include "eval_fixtures.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "io/body_model.h"
#include "io/bvh.h"
#include "io/npy.h"
#include "io/recording.h"
#include "sage/error.h"
#include "gltf_reader.h"
#include "lying_body.h"
#include "test_util.h"

namespace sage::eval {
namespace {

using sage::test::TempDir;

struct Motion {
  at::Tensor rotation_6d;  // (T,132)
  at::Tensor head;         // (T,3)
  geo::Skeleton skeleton;
};

Motion make_motion(int64_t T = 15) {
  Motion m;
  m.skeleton = sage::test::smpl_like_skeleton();
  auto aa = sage::test::smooth_axis_angles(T, 0.6);
  m.rotation_6d = geo::axis_angle_to_6d(aa).reshape({T, 132});
  auto t = at::arange(T, at::kDouble).view({T, 1}) / 60.0;
  m.head = at::cat({0.3 * t, 0.1 * at::sin(t), 1.6 + 0.0 * t}, 1);
  return m;
}

// The same motion on a body whose rest lies flat (bones along local x, as Bandai-Namco's).
Motion make_lying_motion() {
  Motion m = make_motion();
  std::vector<double> flat;
  for (const auto& o : sage::test::kLyingBodyOffsets) flat.insert(flat.end(), o.begin(), o.end());
  m.skeleton.offsets = at::tensor(flat, at::kDouble).view({22, 3});
  return m;
}

TEST(Export, NpzPosesAndTransRoundTripToTheSameBody) {
  TempDir dir;
  auto m = make_motion();
  auto path = dir.file("out.npz");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);

  auto amass = io::load_amass(path);
  EXPECT_EQ(amass.gender, "neutral");
  EXPECT_DOUBLE_EQ(amass.fps, 60);
  ASSERT_EQ(amass.poses.sizes(), at::IntArrayRef({15, 66}));
  // SMPL convention on the file's own (T-pose) skeleton: FK with trans gives the placed body.
  auto npz = io::read_npz(path);
  geo::Skeleton file_skeleton = m.skeleton;
  file_skeleton.offsets = io::npz_get(npz, "skeleton_offsets", path).tensor.to(at::kDouble);
  auto rotations = geo::axis_angle_to_matrix(amass.poses.view({15, 22, 3}));
  auto fk = geo::forward_kinematics(file_skeleton, rotations, amass.trans);
  auto placed = place_motion(m.rotation_6d, m.head, m.skeleton).positions;
  EXPECT_LT((fk.positions - placed).abs().max().item<double>(), 1e-9);
  EXPECT_TRUE(at::allclose(fk.positions.select(1, 15), m.head, 1e-9, 1e-9));
  // The rest is the T-pose: left wrist straight out along +x from the left shoulder.
  auto rest = file_skeleton.rest_positions();
  auto arm = rest[20] - rest[16];
  EXPECT_GT(arm[0].item<double>(), 0.4);
  EXPECT_LT(arm.narrow(0, 1, 2).abs().max().item<double>(), 1e-9);
  // Read back into the model's frames: the network's rotations, and its body.
  auto expected = geo::sixd_to_matrix(m.rotation_6d.view({15, 22, 6}));
  auto back = geo::axis_angle_to_matrix(read_prediction(path).view({15, 22, 3}));
  EXPECT_LT((back - expected).abs().max().item<double>(), 1e-9);
  EXPECT_LT((read_skeleton(path).offsets - m.skeleton.offsets.to(at::kDouble)).abs().max().item<double>(),
            1e-12);
}

// A body whose rest lies flat (bones along local x, as Bandai-Namco's) is written standing in
// the T-pose, y-up, with End Sites along the leaves' bones, and its motion where it was.
TEST(Export, BvhOfALyingBodyStandsInTheTPose) {
  TempDir dir;
  auto m = make_lying_motion();
  auto path = dir.file("lying.bvh");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);
  auto bvh = io::read_bvh(path);
  auto index = [&](const std::string& name) {
    for (size_t i = 0; i < bvh.joints.size(); ++i)
      if (bvh.joints[i].name == name) return i;
    ADD_FAILURE() << name;
    return size_t(0);
  };
  auto offset = [&](const std::string& name) { return bvh.joints[index(name)].offset; };
  for (const char* bone : {"l_knee", "l_ankle", "r_knee", "r_ankle"}) {  // legs down (y-up)
    EXPECT_LT(offset(bone)[1], -0.3) << bone;
    EXPECT_NEAR(offset(bone)[0], 0, 1e-9) << bone;
    EXPECT_NEAR(offset(bone)[2], 0, 1e-9) << bone;
  }
  for (const char* bone : {"l_elbow", "l_wrist"}) {  // arms out, horizontal
    EXPECT_GT(offset(bone)[0], 0.2) << bone;
    EXPECT_NEAR(offset(bone)[1], 0, 1e-9) << bone;
  }
  EXPECT_GT(offset("l_foot")[2], 0.1);  // feet forward
  EXPECT_GT(offset("neck")[1], 0.1);    // spine up
  for (const char* leaf : {"head", "l_wrist", "r_wrist", "l_foot", "r_foot"}) {
    const auto& joint = bvh.joints[index(leaf)];
    ASSERT_TRUE(joint.has_end_site) << leaf;
    double length = 0;
    for (double v : joint.end_site) length += v * v;
    EXPECT_GE(std::sqrt(length), 0.05 - 1e-9) << leaf;
  }
  for (size_t i = 1; i < bvh.joints.size(); ++i) {  // no zero-length bone: spine2 is folded
    double length = 0;
    for (double v : bvh.joints[i].offset) length += v * v;
    EXPECT_GT(std::sqrt(length), 0.04) << bvh.joints[i].name;
  }
  // Every joint where the model put it, but spine2 (on spine1 in the model's body): midway
  // between spine1 and spine3.
  auto placed = place_motion(m.rotation_6d, m.head, m.skeleton).positions.clone();
  placed.select(1, 6).copy_((placed.select(1, 3) + placed.select(1, 9)) / 2);
  auto z_up = at::matmul(bvh.joint_positions(), z_up_to_y_up());
  for (size_t i = 0; i < bvh.joints.size(); ++i) {
    const int j = m.skeleton.index_of(bvh.joints[i].name);
    EXPECT_LT((z_up.select(1, int64_t(i)) - placed.select(1, j)).abs().max().item<double>(), 1e-4)
        << bvh.joints[i].name;
  }
}

// Its .npz keeps the fold: read back, the model's body (spine2 on spine1) and its motion.
TEST(Export, NpzOfALyingBodyReadsBackTheModelsBody) {
  TempDir dir;
  auto m = make_lying_motion();
  auto path = dir.file("lying.npz");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);
  auto npz = io::read_npz(path);
  auto folded = io::npz_get(npz, "skeleton_folded_joints", path).tensor;
  ASSERT_EQ(folded.numel(), 1);
  EXPECT_EQ(folded.item<int64_t>(), 6);
  const geo::Skeleton body = read_skeleton(path);
  EXPECT_LT((body.offsets - m.skeleton.offsets).abs().max().item<double>(), 1e-12);
  const engine::Body engine_body = engine::read_body(path);  // the tracker's reader
  for (size_t j = 0; j < 22; ++j)
    for (size_t k = 0; k < 3; ++k)
      EXPECT_NEAR(engine_body.offsets[j][k], sage::test::kLyingBodyOffsets[j][k], 1e-12) << j;
  // The network's rotations come back exactly, spine1's and spine2's apart again.
  auto rotations = geo::axis_angle_to_matrix(read_prediction(path).view({15, 22, 3}));
  auto expected = geo::sixd_to_matrix(m.rotation_6d.view({15, 22, 6})).to(at::kDouble);
  EXPECT_LT((rotations - expected).abs().max().item<double>(), 1e-9);
  auto amass = io::load_amass(path);
  auto fk = geo::forward_kinematics(body, rotations, amass.trans);
  auto placed = place_motion(m.rotation_6d, m.head, m.skeleton).positions;
  EXPECT_LT((fk.positions - placed).abs().max().item<double>(), 1e-9);
}

TEST(Export, BvhReadsBackWithTheSameJointPositions) {
  TempDir dir;
  auto m = make_motion();
  auto path = dir.file("out.bvh");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);
  auto bvh = io::read_bvh(path);
  EXPECT_NEAR(bvh.fps(), 60, 1e-6);
  ASSERT_EQ(bvh.num_frames(), 15);
  auto placed = place_motion(m.rotation_6d, m.head, m.skeleton).positions;
  auto read = bvh.joint_positions();  // y-up, the file's joint order
  // back to AMASS z-up: (x, y, z)_yup -> (x, -z, y)
  auto z_up = at::matmul(read, z_up_to_y_up());
  ASSERT_EQ(int(bvh.joints.size()), 22);
  double worst = 0;
  for (size_t i = 0; i < bvh.joints.size(); ++i) {
    int j = m.skeleton.index_of(bvh.joints[i].name);
    ASSERT_GE(j, 0) << bvh.joints[i].name;
    const double error = (z_up.select(1, int64_t(i)) - placed.select(1, j)).abs().max().item<double>();
    EXPECT_LT(error, 1e-4) << bvh.joints[i].name;
    worst = std::max(worst, error);
  }
  std::printf("bvh read back: worst joint position error %.3g m\n", worst);
  // y is up in the file: the head is ~0.6 m above the pelvis along +y
  auto head_index = [&] {
    for (size_t i = 0; i < bvh.joints.size(); ++i)
      if (bvh.joints[i].name == "head") return int64_t(i);
    return int64_t(-1);
  }();
  ASSERT_GE(head_index, 0);
  EXPECT_NEAR(read[0][head_index][1].item<double>(), 1.6, 1e-4);
}

// The .glb of `sage infer`, read back by the test's own GLB reader: y-up, every joint where the
// prediction is placed, to 1 mm, at 60 fps.
TEST(Export, GlbReadsBackWithTheSameJointPositions) {
  TempDir dir;
  auto m = make_motion();
  auto path = dir.file("out.glb");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);
  auto motion = sage::test::glb_motion(sage::test::parse_glb(sage::test::read_bytes(path)), 22);
  ASSERT_EQ(motion.positions.size(), 15u);
  EXPECT_NEAR(motion.times[1] - motion.times[0], 1.0 / 60, 1e-7);
  auto placed = place_motion(m.rotation_6d, m.head, m.skeleton).positions;
  auto y_up = at::matmul(placed, z_up_to_y_up().t());  // (x, y, z) -> (x, z, -y)
  double worst = 0;
  for (int64_t t = 0; t < 15; ++t)
    for (int i = 0; i < 22; ++i) {
      const int j = m.skeleton.index_of(motion.names[size_t(i)]);
      ASSERT_GE(j, 0) << motion.names[size_t(i)];
      for (int k = 0; k < 3; ++k)
        worst = std::max(worst, std::abs(motion.positions[size_t(t)][size_t(i)][size_t(k)] -
                                         y_up[t][j][k].item<double>()));
    }
  std::printf("glb read back: worst joint position error %.3g m\n", worst);
  EXPECT_LT(worst, 1e-3);
  EXPECT_NEAR(motion.positions[0][size_t(m.skeleton.index_of("head"))][1], 1.6, 1e-4);  // y is up
}

// `sage prepare bvh` reads the project's own BVH (SMPL names, no map): the prepared sequence's
// joints are the exported body's.
TEST(Export, PrepareReadsTheProjectsOwnBvh) {
  TempDir dir;
  auto m = make_motion();
  auto path = dir.file("out.bvh");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);
  auto result = data::retarget_bvh(io::read_bvh(path), path);
  EXPECT_EQ(result.map.naming, "smpl");
  EXPECT_EQ(result.units.metres_per_unit, 1.0);
  EXPECT_EQ(result.resampling, "as is");
  auto placed = place_motion(m.rotation_6d, m.head, m.skeleton).positions;
  const auto& joints = result.sequence.joints_world;  // 60 fps, first frame dropped
  ASSERT_EQ(joints.size(0), 14);
  EXPECT_LT((joints - placed.slice(0, 1)).abs().max().item<double>(), 1e-4);
}

TEST(Export, SkeletonReadsBackFromAnExportedMotionAndAPreparedSequence) {
  TempDir dir;
  auto m = make_motion();
  auto path = dir.file("out.npz");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);
  auto skeleton = read_skeleton(path);
  EXPECT_EQ(skeleton.parents, m.skeleton.parents);
  EXPECT_EQ(skeleton.names, m.skeleton.names);
  EXPECT_TRUE(at::allclose(skeleton.offsets, m.skeleton.offsets.to(at::kDouble)));

  auto R = geo::axis_angle_to_matrix(sage::test::smooth_axis_angles(6));
  auto seq = data::build_sequence(R, at::zeros({6, 3}, at::kDouble), m.skeleton, 60, false);
  auto seq_path = dir.file("seq.npz");
  data::write_sequence(seq_path, seq);
  EXPECT_TRUE(at::allclose(read_skeleton(seq_path).offsets, m.skeleton.offsets.to(at::kDouble), 1e-6, 1e-6));
  // the head positions inside the sparse input are the head joint's
  auto head = head_positions_from_sparse(seq.sparse);
  EXPECT_TRUE(at::allclose(head, seq.joints_world.select(1, 15), 1e-6, 1e-6));

  io::write_npz(dir.file("other.npz"), {{"x", at::zeros({3})}});
  EXPECT_THROW(read_skeleton(dir.file("other.npz")), sage::Error);

  // `sage infer --input` takes a prepared sequence for its sparse input.
  auto input = read_sparse_input(seq_path, "", 20);
  EXPECT_TRUE(at::equal(input.sparse, seq.sparse.to(at::kFloat)));
  EXPECT_TRUE(at::allclose(input.head_positions, seq.joints_world.select(1, 15).to(at::kDouble), 1e-6, 1e-6));
  try {
    read_sparse_input(dir.file("other.npz"), "", 20);
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("\"sparse\""), std::string::npos) << e.what();
  }
  io::write_npy(dir.file("short.npy"), at::zeros({5, 50}));
  try {
    read_sparse_input(dir.file("short.npy"), "", 20);
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("(5, 50)"), std::string::npos) << e.what();  // the shape
  }
}

TEST(Export, InferInputsFromRecordingsAndSparseFiles) {
  TempDir dir;
  const int64_t T = 8;
  auto R = geo::axis_angle_to_matrix(sage::test::smooth_axis_angles(T).narrow(1, 0, 3));
  auto p = at::rand({T, 3, 3}, at::kDouble);
  io::write_recording_csv(dir.file("rec.csv"), R, p, 60);
  auto input = read_sparse_input(dir.file("rec.csv"), "", 20);
  ASSERT_EQ(input.sparse.sizes(), at::IntArrayRef({T, 54}));
  EXPECT_EQ(input.sparse.scalar_type(), at::kFloat);
  EXPECT_TRUE(at::allclose(input.head_positions, p.select(1, 0), 1e-8, 1e-8));
  EXPECT_EQ(input.warnings.size(), 1u);  // shorter than the window

  io::write_npy(dir.file("sparse.npy"), input.sparse);
  auto again = read_sparse_input(dir.file("sparse.npy"), "", 20);
  EXPECT_TRUE(at::equal(again.sparse, input.sparse));
  EXPECT_TRUE(at::allclose(again.head_positions, p.select(1, 0), 1e-6, 1e-6));
  EXPECT_THROW(read_sparse_input(dir.file("sparse.npy"), "openxr", 20), sage::Error);
  io::write_npy(dir.file("wrong.npy"), at::zeros({T, 50}));
  EXPECT_THROW(read_sparse_input(dir.file("wrong.npy"), "", 20), sage::Error);

  auto m = make_motion();
  try {
    write_prediction(dir.file("out.bvh"), m.rotation_6d, m.head, std::nullopt, 60);
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("give --skeleton"), std::string::npos) << e.what();
  }
  write_prediction(dir.file("out.npy"), m.rotation_6d, m.head, std::nullopt, 60);
  EXPECT_TRUE(std::filesystem::exists(dir.file("out.npy")));
}

TEST(Export, NpyKeepsThe6dOutput) {
  TempDir dir;
  auto m = make_motion();
  auto path = dir.file("out.npy");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);
  auto back = io::read_npy(path).tensor;
  EXPECT_EQ(back.scalar_type(), at::kFloat);
  EXPECT_TRUE(at::allclose(back.to(at::kDouble), m.rotation_6d, 1e-6, 1e-6));
}

TEST(Export, RejectsUnknownExtensionsAndShapes) {
  auto m = make_motion();
  try {
    write_motion("/tmp/out.fbx", m.rotation_6d, m.head, m.skeleton, 60);
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("unknown output format '.fbx'"), std::string::npos);
  }
  EXPECT_EQ(motion_format_for("a/B.NPZ"), MotionFormat::Npz);
  EXPECT_THROW(place_motion(m.rotation_6d.narrow(1, 0, 66), m.head, m.skeleton), sage::Error);
}

}  // namespace
}  // namespace sage::eval
