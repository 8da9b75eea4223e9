#include <gtest/gtest.h>

#include "eval/export.h"
#include "eval/metrics.h"
#include "eval_fixtures.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "io/body_model.h"
#include "io/bvh.h"
#include "io/npy.h"
#include "sage/error.h"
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

TEST(Export, NpzPosesAndTransRoundTripToTheSameBody) {
  TempDir dir;
  auto m = make_motion();
  auto path = dir.file("out.npz");
  write_motion(path, m.rotation_6d, m.head, m.skeleton, 60);

  auto amass = io::load_amass(path);
  EXPECT_EQ(amass.gender, "neutral");
  EXPECT_DOUBLE_EQ(amass.fps, 60);
  ASSERT_EQ(amass.poses.sizes(), at::IntArrayRef({15, 66}));
  auto expected = geo::sixd_to_matrix(m.rotation_6d.view({15, 22, 6}));
  auto back = geo::axis_angle_to_matrix(amass.poses.view({15, 22, 3}));
  EXPECT_TRUE(at::allclose(back, expected, 1e-9, 1e-9));
  // SMPL convention: FK with trans puts the head on the observation
  auto fk = geo::forward_kinematics(m.skeleton, back, amass.trans);
  EXPECT_TRUE(at::allclose(fk.positions.select(1, 15), m.head, 1e-9, 1e-9));

  auto npz = io::read_npz(path);
  EXPECT_TRUE(io::npz_has(npz, "skeleton_offsets"));
  EXPECT_TRUE(at::allclose(io::npz_get(npz, "skeleton_offsets", path).tensor,
                           m.skeleton.offsets.to(at::kDouble)));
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
  for (size_t i = 0; i < bvh.joints.size(); ++i) {
    int j = m.skeleton.index_of(bvh.joints[i].name);
    ASSERT_GE(j, 0) << bvh.joints[i].name;
    EXPECT_TRUE(at::allclose(z_up.select(1, int64_t(i)), placed.select(1, j), 1e-4, 1e-4))
        << bvh.joints[i].name;
  }
  // y is up in the file: the head is ~0.6 m above the pelvis along +y
  auto head_index = [&] {
    for (size_t i = 0; i < bvh.joints.size(); ++i)
      if (bvh.joints[i].name == "head") return int64_t(i);
    return int64_t(-1);
  }();
  ASSERT_GE(head_index, 0);
  EXPECT_NEAR(read[0][head_index][1].item<double>(), 1.6, 1e-4);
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
