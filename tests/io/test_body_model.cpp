// SMPL-H body-model npz (rest joints from a generated model against numpy) and AMASS motion
// loading with its validation.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "io/body_model.h"
#include "io/npy.h"
#include "sage/error.h"
#include "hostile_npz.h"
#include "test_util.h"

using namespace sage::io;
using sage::test::run_python;
using sage::test::TempDir;

namespace {

using sage::test::error_of;

// A random SMPL-H-shaped model (50 vertices, 52 joints, 16 betas) and the rest joints numpy
// computes for zero and for given betas. Extra keys as in real model files, one of them a
// pickled object the loader must not need.
const char* kMakeModel = R"(
rng = np.random.default_rng(7)
V, J, B = 50, 52, 16
parents = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
for wrist in (20, 21):
    for finger in range(5):
        parents += [wrist, len(parents), len(parents) + 1]
assert len(parents) == J
kintree = np.array([parents, list(range(J))], dtype=np.int64)
kintree[0, 0] = 4294967295
kintree = kintree.astype(ROOT_DTYPE)
v_template = rng.normal(size=(V, 3))
shapedirs = rng.normal(size=(V, 3, B)) * 0.1
J_regressor = rng.random(size=(J, V))
J_regressor /= J_regressor.sum(axis=1, keepdims=True)
betas = np.linspace(-2, 2, B)
np.savez(OUT + '/model.npz', v_template=v_template, shapedirs=shapedirs, J_regressor=J_regressor,
         kintree_table=kintree, f=np.zeros((3, 3), np.uint32), bs_style=np.array('lbs'),
         junk=np.array([{'x': 1}], dtype=object))
np.save(OUT + '/betas.npy', betas)
np.save(OUT + '/joints0.npy', J_regressor @ v_template)
np.save(OUT + '/joints_betas.npy', J_regressor @ (v_template + shapedirs @ betas))
np.save(OUT + '/joints_4betas.npy', J_regressor @ (v_template + shapedirs[:, :, :4] @ betas[:4]))
)";

void make_model(const std::string& dir, const std::string& root_dtype) {
  std::string script = "OUT = r'" + dir + "'\nROOT_DTYPE = " + root_dtype + "\n" + kMakeModel;
  ASSERT_EQ(run_python(script), 0);
}

TEST(BodyModel, RestJointsMatchNumpyWithAndWithoutBetas) {
  SKIP_WITHOUT_PYTHON();
  TempDir dir;
  make_model(dir.path(), "np.uint32");
  at::Tensor betas = read_npy(dir.file("betas.npy")).tensor;

  BodyModel zero = load_body_model(dir.file("model.npz"));
  EXPECT_EQ(zero.num_vertices, 50);
  EXPECT_EQ(zero.num_betas, 16);
  ASSERT_EQ(zero.rest_joints.sizes().vec(), (std::vector<int64_t>{52, 3}));
  EXPECT_EQ(zero.rest_joints.scalar_type(), at::kDouble);
  EXPECT_TRUE(zero.rest_joints.allclose(read_npy(dir.file("joints0.npy")).tensor, 1e-12, 1e-12));

  BodyModel shaped = load_body_model(dir.file("model.npz"), betas);
  EXPECT_TRUE(shaped.rest_joints.allclose(read_npy(dir.file("joints_betas.npy")).tensor, 1e-12, 1e-12));
  EXPECT_FALSE(shaped.rest_joints.allclose(zero.rest_joints, 1e-3, 1e-3));  // betas matter

  BodyModel four = load_body_model(dir.file("model.npz"), betas.narrow(0, 0, 4));
  EXPECT_TRUE(four.rest_joints.allclose(read_npy(dir.file("joints_4betas.npy")).tensor, 1e-12, 1e-12));

  // Kinematic tree: the uint32 sentinel root becomes -1, hands hang off the wrists.
  ASSERT_EQ(zero.parents.size(), 52u);
  EXPECT_EQ(zero.parents[0], -1);
  EXPECT_EQ(zero.parents[15], 12);
  EXPECT_EQ(zero.parents[22], 20);
  EXPECT_EQ(zero.parents[23], 22);
  EXPECT_EQ(zero.parents[37], 21);
  EXPECT_EQ(zero.parents[51], 50);

  sage::geo::Skeleton body = zero.body_skeleton();
  EXPECT_EQ(body.num_joints(), 22);
  EXPECT_EQ(body.parents,
            std::vector<int>(sage::geo::smpl::kParents.begin(), sage::geo::smpl::kParents.end()));
  EXPECT_TRUE(body.rest_positions().to(at::kDouble).allclose(zero.rest_joints.narrow(0, 0, 22), 1e-9, 1e-9));

  EXPECT_CONTAINS(
      error_of([&] { load_body_model(dir.file("model.npz"), torch::zeros({17}, torch::kDouble)); }),
      "got 17 betas, the model has 16");
}

TEST(BodyModel, MinusOneRootAndBadTrees) {
  SKIP_WITHOUT_PYTHON();
  TempDir dir;
  make_model(dir.path(), "np.int64");
  NpzArchive npz =
      read_npz(dir.file("model.npz"), {"v_template", "shapedirs", "J_regressor", "kintree_table"});
  std::map<std::string, at::Tensor> arrays;
  for (const auto& [k, v] : npz) arrays[k] = v.tensor;
  arrays["kintree_table"][0][0] = -1;
  write_npz(dir.file("minus1.npz"), arrays);
  EXPECT_EQ(load_body_model(dir.file("minus1.npz")).parents[0], -1);

  arrays["kintree_table"][0][5] = 30;  // parent after child
  write_npz(dir.file("order.npz"), arrays);
  EXPECT_CONTAINS(error_of([&] { load_body_model(dir.file("order.npz")); }),
                  "order.npz[kintree_table]: joint 5 has parent 30");

  arrays.erase("kintree_table");
  write_npz(dir.file("nokin.npz"), arrays);
  EXPECT_CONTAINS(error_of([&] { load_body_model(dir.file("nokin.npz")); }),
                  "nokin.npz[kintree_table]: missing key: not an SMPL/SMPL-H body model (the file has: "
                  "J_regressor, shapedirs, v_template)");

  arrays = {};
  for (const auto& [k, v] : npz) arrays[k] = v.tensor;
  arrays["J_regressor"] = arrays["J_regressor"].narrow(1, 0, 40);
  write_npz(dir.file("reg.npz"), arrays);
  EXPECT_CONTAINS(
      error_of([&] { load_body_model(dir.file("reg.npz")); }),
      "reg.npz[J_regressor]: expected a numeric array of shape (*, 50), got float64 array of shape (52, 40)");
}

TEST(Amass, LoadsBothFrameRateKeys) {
  TempDir dir;
  at::Tensor poses = torch::linspace(-1, 1, 10 * 156, torch::kDouble).reshape({10, 156});
  at::Tensor trans = torch::arange(30, torch::kDouble).reshape({10, 3}) * 0.01;
  at::Tensor betas = torch::arange(16, torch::kDouble) * 0.1;
  write_npz(dir.file("old.npz"),
            {{"poses", poses},
             {"trans", trans},
             {"betas", betas},
             {"mocap_framerate", torch::tensor(120.0, torch::kDouble)}},
            {{"gender", "female"}});
  AmassMotion m = load_amass(dir.file("old.npz"));
  EXPECT_TRUE(m.poses.equal(poses));
  EXPECT_TRUE(m.trans.equal(trans));
  EXPECT_TRUE(m.betas.equal(betas));
  EXPECT_EQ(m.gender, "female");
  EXPECT_EQ(m.fps, 120.0);
  EXPECT_EQ(m.where, dir.file("old.npz"));

  write_npz(dir.file("new.npz"),
            {{"poses", poses.to(at::kFloat)},
             {"trans", trans},
             {"betas", betas},
             {"mocap_frame_rate", torch::tensor(60.0, torch::kDouble)}},
            {{"gender", "neutral"}}, /*deflate=*/true);
  AmassMotion n = load_amass(dir.file("new.npz"));
  EXPECT_EQ(n.fps, 60.0);
  EXPECT_EQ(n.poses.scalar_type(), at::kDouble);
  EXPECT_TRUE(n.poses.allclose(poses, 1e-6, 1e-6));
}

TEST(Amass, RealSample) {
  std::string path = std::string(SAGE_SHARED_DIR) + "/reference/amass_sample.npz";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " not present";
  AmassMotion m = load_amass(path);
  EXPECT_EQ(m.poses.sizes().vec(), (std::vector<int64_t>{601, 156}));
  EXPECT_EQ(m.trans.sizes().vec(), (std::vector<int64_t>{601, 3}));
  EXPECT_EQ(m.betas.size(0), 16);
  EXPECT_EQ(m.gender, "male");
  EXPECT_EQ(m.fps, 120.0);
  EXPECT_EQ(m.poses[0][0].item<double>(), 0x1.c6478c892919cp-1);
}

TEST(Amass, BadFilesNameTheKey) {
  TempDir dir;
  at::Tensor poses = torch::zeros({10, 156}, torch::kDouble);
  at::Tensor trans = torch::zeros({10, 3}, torch::kDouble);
  at::Tensor rate = torch::tensor(30.0, torch::kDouble);
  auto load_error = [&](const std::string& name, const std::map<std::string, at::Tensor>& arrays) {
    sage::test::write_unchecked_npz(dir.file(name), arrays, {{"gender", "male"}});
    return error_of([&] { load_amass(dir.file(name)); });
  };
  EXPECT_CONTAINS(load_error("a.npz", {{"trans", trans}, {"mocap_framerate", rate}}),
                  "a.npz[poses]: missing key");
  EXPECT_CONTAINS(
      load_error("b.npz", {{"poses", poses}, {"trans", trans.narrow(0, 0, 9)}, {"mocap_framerate", rate}}),
      "b.npz[trans]: expected a numeric array of shape (10, 3), got float64 array of shape (9, 3)");
  EXPECT_CONTAINS(
      load_error("c.npz", {{"poses", poses.narrow(1, 0, 63)}, {"trans", trans}, {"mocap_framerate", rate}}),
      "c.npz[poses]: expected shape (T, 3*J)");
  at::Tensor nan_poses = poses.clone();
  nan_poses[7][3] = std::nan("");
  EXPECT_CONTAINS(load_error("d.npz", {{"poses", nan_poses}, {"trans", trans}, {"mocap_framerate", rate}}),
                  "d.npz[poses]: contains NaN or infinite values (first at frame 7)");
  EXPECT_CONTAINS(load_error("e.npz", {{"poses", poses}, {"trans", trans}}),
                  "e.npz[mocap_framerate]: missing key");
  EXPECT_CONTAINS(load_error("f.npz", {{"poses", poses}, {"trans", trans}, {"mocap_framerate", -rate}}),
                  "f.npz[mocap_framerate]: expected a positive frame rate");
  EXPECT_CONTAINS(
      load_error("g.npz", {{"poses", poses.to(at::kBool)}, {"trans", trans}, {"mocap_framerate", rate}}),
      "g.npz[poses]: expected a numeric array");
}

}  // namespace
