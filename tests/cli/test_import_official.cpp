// sage import-official end to end: the PyTorch reference networks (tests/model/reference) with
// random weights saved in the released layout, imported, then `sage infer` must reproduce the
// reference pipeline; broken releases must fail naming the file and the keys.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>

#include <nlohmann/json.hpp>

#include "io/bvh.h"
#include "io/model_file.h"
#include "io/npy.h"
#include "engine/body.h"
#include "engine/config.h"
#include "sage/tracker.h"
#include "../model/model_test_util.h"
#include "lying_body.h"
#include "test_util.h"

namespace {

// Writes <out>/release/{upper_vqvae,lower_vqvae,decoder,refiner}/best.pth.tar as the release
// does (the lower vqvae and refiner wrapped under "state_dict", as training checkpoints are, to
// cover both forms), the input sparse.npy and the reference output expected.npy.
const char* kReleaseWriter = R"PY(
import json, os, torch
sys.path.insert(0, os.path.join(os.environ['SAGE_SOURCE_DIR'], 'tests', 'model', 'reference'))
import sage_reference
out = os.environ['SAGE_IMPORT_DIR']
doc = json.load(open(os.path.join(out, 'tiny.json')))
torch.manual_seed(7)
model = sage_reference.Sage(doc['model']).eval()
with torch.no_grad():
    for name, p in model.named_parameters():
        if 'embeddings' in name: p.copy_(torch.randn_like(p) * 0.5)
        elif p.dim() >= 2: p.copy_(torch.randn_like(p) / (p[0].numel() ** 0.5))
        elif 'ln' in name and name.endswith('weight'): p.copy_(1 + 0.1 * torch.randn_like(p))
        else: p.copy_(0.1 * torch.randn_like(p))
def save(obj, folder):
    os.makedirs(os.path.join(out, 'release', folder), exist_ok=True)
    torch.save(obj, os.path.join(out, 'release', folder, 'best.pth.tar'))
save(model.vqvae_upper.state_dict(), 'upper_vqvae')
save({'state_dict': model.vqvae_lower.state_dict(), 'epoch': 99}, 'lower_vqvae')
opt = torch.optim.AdamW(model.decoder.parameters(), lr=1e-4)
save({'upper_state_dict': model.diffusion_upper.state_dict(), 'lower_state_dict': model.diffusion_lower.state_dict(),
      'decoder_state_dict': model.decoder.state_dict(), 'epoch': 12, 'optimizer': opt.state_dict()}, 'decoder')
save({'state_dict': model.refiner.state_dict(), 'best_mpjpe': 3.1}, 'refiner')
torch.manual_seed(8)
sparse = torch.randn(13, 54)
with torch.no_grad():
    expected = model.sequence(sparse)
np.save(os.path.join(out, 'sparse.npy'), sparse.numpy())
counts = {name: sum(p.numel() for p in m.parameters()) for name, m in model.named_children()}
json.dump(dict(counts, total=sum(counts.values())), open(os.path.join(out, 'counts.json'), 'w'))
np.save(os.path.join(out, 'expected.npy'), expected.numpy())
# A broken release: one tensor renamed, one mis-shaped in the decoder file.
sd = model.decoder.state_dict()
sd['renamed.weight'] = sd.pop('post_quant_emb.weight')
sd['post_quant_emb.bias'] = torch.zeros(3)
save({'upper_state_dict': model.diffusion_upper.state_dict(), 'lower_state_dict': model.diffusion_lower.state_dict(),
      'decoder_state_dict': sd}, '../broken/decoder')
for folder in ('upper_vqvae', 'lower_vqvae', 'refiner'):
    os.makedirs(os.path.join(out, 'broken', folder), exist_ok=True)
    os.link(os.path.join(out, 'release', folder, 'best.pth.tar'), os.path.join(out, 'broken', folder, 'best.pth.tar'))
# A release whose networks stand still, as the released ones do for a user standing: the
# decoder's last layers output the root turned from SMPL's y-up rest into AMASS's z-up world
# (rotation 6D: columns x -> x, y -> z) and every other joint at rest; the refiner adds nothing.
with torch.no_grad():
    for layer, bias in ((model.decoder.reg_root[2], [1., 0., 0., 0., 0., 1.]),
                        (model.decoder.reg_body[2], [1., 0., 0., 0., 1., 0.] * 21),
                        (model.refiner.linear, [0.] * 132)):
        layer.weight.zero_()
        layer.bias.copy_(torch.tensor(bias))
os.rename(os.path.join(out, 'release'), os.path.join(out, 'moving'))
save(model.vqvae_upper.state_dict(), 'upper_vqvae')
save(model.vqvae_lower.state_dict(), 'lower_vqvae')
save({'upper_state_dict': model.diffusion_upper.state_dict(), 'lower_state_dict': model.diffusion_lower.state_dict(),
      'decoder_state_dict': model.decoder.state_dict()}, 'decoder')
save(model.refiner.state_dict(), 'refiner')
os.rename(os.path.join(out, 'release'), os.path.join(out, 'standing'))
os.rename(os.path.join(out, 'moving'), os.path.join(out, 'release'))
)PY";

class ImportOfficial : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!sage::test::python_available()) return;
    dir_ = new sage::test::TempDir();
    // Complete (every field spelled out) for the reference, which reads no defaults.
    std::ofstream(dir_->file("tiny.json"))
        << sage::engine::model_config_document(sage::test::tiny_model_config());
    setenv("SAGE_IMPORT_DIR", dir_->path().c_str(), 1);
    setenv("SAGE_SOURCE_DIR", SAGE_SOURCE_DIR, 1);
    written_ = sage::test::run_python(kReleaseWriter) == 0;
    // Every test starts from the full-precision import (each may run in its own process).
    if (written_)
      import_ = sage_cli("import-official " + file("release") + " -o " + file("tiny.sage") + " --preset " +
                         file("tiny.json"));
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  void SetUp() override {
    SKIP_WITHOUT_PYTHON();
    ASSERT_TRUE(written_) << "the Python release writer failed";
    ASSERT_EQ(import_.exit_code, 0) << import_.out;
  }
  static sage::test::CommandResult sage_cli(const std::string& args) {
    return sage::test::run_command(std::string(SAGE_BINARY) + " " + args);
  }
  static std::string file(const std::string& name) { return dir_->file(name); }

  static inline sage::test::TempDir* dir_ = nullptr;
  static inline bool written_ = false;
  static inline sage::test::CommandResult import_;
};

TEST_F(ImportOfficial, ImportedModelReproducesTheReferencePipeline) {
  EXPECT_NE(import_.out.find("wrote " + file("tiny.sage")), std::string::npos) << import_.out;
  auto model = sage::io::load_model_file(file("tiny.sage"));
  EXPECT_NE(model.config_json.find("\"tiny\""), std::string::npos);
  EXPECT_NE(model.meta_json.find("official SAGE release"), std::string::npos);
  for (const char* prefix :
       {"vqvae_upper.", "vqvae_lower.", "diffusion_upper.", "diffusion_lower.", "decoder.", "refiner."}) {
    bool found = false;
    for (const auto& [name, t] : model.tensors) found = found || name.rfind(prefix, 0) == 0;
    EXPECT_TRUE(found) << prefix;
  }

  // float32: the default bf16 products are not meant to hold 1e-4. The network's own output:
  // the imported model carries a body, so the locks would apply by default.
  auto inferred =
      sage_cli("-q infer --model " + file("tiny.sage") + " --input " + file("sparse.npy") + " --output " +
               file("out.npy") + " --init-noise-sigma 0 --backend generic --no-ik --no-foot-lock");
  ASSERT_EQ(inferred.exit_code, 0) << inferred.out;
  at::Tensor got = sage::io::read_npy(file("out.npy")).tensor;
  at::Tensor want = sage::io::read_npy(file("expected.npy")).tensor;
  ASSERT_EQ(got.sizes(), want.sizes());
  double diff = (got.to(at::kDouble) - want.to(at::kDouble)).abs().max().item<double>();
  EXPECT_LT(diff, 1e-4);
  EXPECT_GT(want.abs().max().item<double>(), 0.1) << "the reference output is degenerate";
}

TEST_F(ImportOfficial, HalfPrecisionModelStaysClose) {
  auto imported = sage_cli("-q import-official " + file("release") + " -o " + file("half.sage") +
                           " --preset " + file("tiny.json") + " --half");
  ASSERT_EQ(imported.exit_code, 0) << imported.out;
  EXPECT_LT(std::filesystem::file_size(file("half.sage")),
            std::filesystem::file_size(file("tiny.sage")) * 0.6);
  auto inferred =
      sage_cli("-q infer --model " + file("half.sage") + " --input " + file("sparse.npy") + " --output " +
               file("half_out.npy") + " --init-noise-sigma 0 --backend generic --no-ik --no-foot-lock");
  ASSERT_EQ(inferred.exit_code, 0) << inferred.out;
  at::Tensor got = sage::io::read_npy(file("half_out.npy")).tensor;
  at::Tensor want = sage::io::read_npy(file("expected.npy")).tensor;
  EXPECT_LT((got - want).abs().max().item<double>(), 0.02);
}

TEST_F(ImportOfficial, BrokenReleaseNamesFileAndKeys) {
  auto r = sage_cli("import-official " + file("broken") + " -o " + file("broken.sage") + " --preset " +
                    file("tiny.json"));
  EXPECT_NE(r.exit_code, 0);
  for (const char* part :
       {"decoder/best.pth.tar[decoder_state_dict]", "1 missing key (post_quant_emb.weight)",
        "1 unexpected key (renamed.weight)", "post_quant_emb.bias: file [3]"})
    EXPECT_NE(r.out.find(part), std::string::npos) << part << " not in: " << r.out;
  EXPECT_FALSE(std::filesystem::exists(file("broken.sage")));

  auto missing = sage_cli("import-official " + file("release") + "/upper_vqvae -o " + file("x.sage"));
  EXPECT_NE(missing.exit_code, 0);
  EXPECT_NE(missing.out.find("upper_vqvae/best.pth.tar"), std::string::npos) << missing.out;
  auto wrong_preset =
      sage_cli("import-official " + file("release") + " -o " + file("y.sage") + " --preset sage-small");
  EXPECT_NE(wrong_preset.exit_code, 0);
  EXPECT_NE(wrong_preset.out.find("upper_vqvae/best.pth.tar"), std::string::npos) << wrong_preset.out;
  EXPECT_NE(wrong_preset.out.find("mis-shaped"), std::string::npos) << wrong_preset.out;
}

TEST_F(ImportOfficial, InspectSummarisesTheModelFile) {
  auto r = sage_cli("inspect " + file("tiny.sage"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  for (const char* part : {"sage model file", "format version 1", "tiny", "official SAGE release"})
    EXPECT_NE(r.out.find(part), std::string::npos) << part << " not in: " << r.out;
  // Parameter counts as PyTorch counts them (buffers apart), per module and in total.
  auto counts = nlohmann::json::parse(sage::test::read_bytes(file("counts.json")));
  for (const auto& [module, count] : counts.items()) {
    std::string line = r.out.substr(r.out.find("\n  " + module + " ") + 1);
    line = line.substr(0, line.find('\n'));
    EXPECT_NE(line.find(" " + std::to_string(count.get<int64_t>())), std::string::npos)
        << module << " " << count << " not in line: " << line;
  }
}

// The body an imported model carries: meta skeleton_offsets (22x3) as a trained model's.
sage::engine::Body meta_body(const std::string& model_path) {
  const auto body =
      sage::engine::body_from_model_meta(sage::io::load_model_file(model_path).meta_json, model_path);
  if (!body) throw std::runtime_error(model_path + " carries no body");
  return *body;
}

void expect_same_body(const sage::engine::Body& got, const sage::engine::Body& want) {
  for (size_t j = 0; j < 22; ++j)
    for (size_t k = 0; k < 3; ++k) EXPECT_NEAR(got.offsets[j][k], want.offsets[j][k], 1e-9) << j << "," << k;
}

TEST_F(ImportOfficial, ImportedModelCarriesTheDefaultBody) {
  expect_same_body(meta_body(file("tiny.sage")), sage::engine::default_smpl_rest_body());
  auto meta = nlohmann::json::parse(sage::io::load_model_file(file("tiny.sage")).meta_json);
  EXPECT_EQ(meta["skeleton_parents"].size(), 22u);
  EXPECT_NE(meta["body"].get<std::string>().find("default"), std::string::npos);
}

TEST_F(ImportOfficial, BodyFileIsPutInSmplRest) {
  // A prepared sequence's skeleton (Bandai-Namco's lying rest) is stood up in SMPL's rest.
  std::vector<double> lying_flat;
  for (const auto& o : sage::test::kLyingBodyOffsets) lying_flat.insert(lying_flat.end(), o.begin(), o.end());
  sage::io::write_npz(
      file("lying.npz"),
      {{"skeleton_parents", torch::tensor(std::vector<int64_t>(sage::engine::smpl::kParents.begin(),
                                                               sage::engine::smpl::kParents.end()))},
       {"skeleton_offsets", torch::tensor(lying_flat, torch::kDouble).reshape({22, 3})}});
  auto r = sage_cli("-q import-official " + file("release") + " -o " + file("lying.sage") + " --preset " +
                    file("tiny.json") + " --body " + file("lying.npz"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const sage::engine::Body lying = sage::engine::read_body(file("lying.npz"));
  expect_same_body(meta_body(file("lying.sage")), sage::engine::in_smpl_rest(lying));
  const auto stood = meta_body(file("lying.sage"));
  EXPECT_LT(stood.offsets[4][1], -0.35);  // the thigh points down SMPL's y

  auto missing = sage_cli("import-official " + file("release") + " -o " + file("m.sage") + " --preset " +
                          file("tiny.json") + " --body " + file("no-such.npz"));
  EXPECT_NE(missing.exit_code, 0);
  EXPECT_CONTAINS(missing.out, "no-such.npz");
  std::ofstream(file("not-a-body.npz")) << "not a zip";
  auto bad = sage_cli("import-official " + file("release") + " -o " + file("b.sage") + " --preset " +
                      file("tiny.json") + " --body " + file("not-a-body.npz"));
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_CONTAINS(bad.out, "not-a-body.npz");
  EXPECT_FALSE(std::filesystem::exists(file("b.sage")));
}

TEST_F(ImportOfficial, StandingNetworksStandOnTheDefaultBody) {
  auto r = sage_cli("-q import-official " + file("standing") + " -o " + file("standing.sage") + " --preset " +
                    file("tiny.json"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  for (const auto frame : {sage::WorldConvention::Amass, sage::WorldConvention::OpenXR}) {
    sage::TrackerOptions options;
    options.frame = frame;
    options.backend = "generic";
    options.ik = options.foot_lock = false;  // the networks' body, placed by the head
    sage::Tracker tracker(file("standing.sage"), options);
    const bool z_up = frame == sage::WorldConvention::Amass;
    auto point = [&](float left, float up, float forward) {
      sage::TrackedPose pose;
      pose.position =
          z_up ? std::array<float, 3>{left, -forward, up} : std::array<float, 3>{-left, up, -forward};
      return pose;
    };
    for (int t = 0; t < 30; ++t)
      tracker.push(t / 60.0, point(0, 1.6f, 0), point(0.6f, 1.45f, 0), point(-0.6f, 1.45f, 0));
    sage::BodyPose body;
    ASSERT_TRUE(tracker.latest(body));
    auto up = [&](int j) { return body.joint_positions[size_t(j)][z_up ? 2 : 1]; };
    auto horizontal = [&](int a, int b) {
      const auto& p = body.joint_positions;
      const int h0 = 0, h1 = z_up ? 1 : 2;
      return std::hypot(p[size_t(a)][size_t(h0)] - p[size_t(b)][size_t(h0)],
                        p[size_t(a)][size_t(h1)] - p[size_t(b)][size_t(h1)]);
    };
    // Upright, each joint above the next down the leg, the feet under the head.
    EXPECT_NEAR(up(15), 1.6, 1e-4);
    EXPECT_GT(up(15), up(12));
    EXPECT_GT(up(12), up(0));
    for (int side = 0; side < 2; ++side) {
      EXPECT_GT(up(0), up(4 + side) + 0.3);
      EXPECT_GT(up(4 + side), up(7 + side) + 0.3);
      EXPECT_GT(up(7 + side), up(10 + side));
      EXPECT_LT(horizontal(7 + side, 15), 0.15);
    }
    EXPECT_NEAR(up(15) - up(10), 1.373, 0.01);  // the default body's head over its toes
  }
}

TEST_F(ImportOfficial, EveryRuntimePathRunsTheImportedModel) {
  const std::string model = file("tiny.sage");
  const std::string recording = std::string(SAGE_SOURCE_DIR) + "/examples/walk-elderly.csv";
  // sage infer to every format that places the body, each read back.
  for (const char* out : {"out.bvh", "out.glb", "out.npz"}) {
    auto r = sage_cli("-q infer --model " + model + " --input " + recording + " --output " + file(out));
    ASSERT_EQ(r.exit_code, 0) << out << ": " << r.out;
  }
  EXPECT_GT(sage::io::read_bvh(file("out.bvh")).num_frames(), 100);
  EXPECT_EQ(sage::io::read_npz(file("out.npz")).at("poses").tensor.size(1), 66);
  EXPECT_EQ(sage::test::read_bytes(file("out.glb")).substr(0, 4), "glTF");
  // sage calibrate, then sage infer with the body file.
  auto calibrated = sage_cli("-q calibrate " + recording + " --model " + model + " -o " + file("body.json"));
  ASSERT_EQ(calibrated.exit_code, 0) << calibrated.out;
  auto with_body = sage_cli("-q infer --model " + model + " --input " + recording + " --body " +
                            file("body.json") + " --output " + file("calibrated.bvh"));
  EXPECT_EQ(with_body.exit_code, 0) << with_body.out;
  // The C API (the replay example) and, where Mono is, the C# binding.
  const std::filesystem::path build = std::filesystem::path(SAGE_BINARY).parent_path();
  const std::string environment = "OMP_NUM_THREADS=1 LD_LIBRARY_PATH=" + build.string() + " ";
  auto replay = sage::test::run_command(environment + (build / "sage_replay").string() + " " + model + " " +
                                        recording + " " + file("replay.csv"));
  ASSERT_EQ(replay.exit_code, 0) << replay.out;
  const std::string bodies = sage::test::read_bytes(file("replay.csv"));
  EXPECT_GT(std::count(bodies.begin(), bodies.end(), '\n'), 100);
#ifdef SAGE_CSHARP_REPLAY
  if (sage::test::run_command("command -v mono").exit_code == 0) {
    auto csharp = sage::test::run_command(environment + "mono " + SAGE_CSHARP_REPLAY + " " + model + " " +
                                          recording + " " + file("replay_csharp.csv"));
    EXPECT_EQ(csharp.exit_code, 0) << csharp.out;
  }
#endif
  // Python: Model.infer and the Tracker (where the build has the module).
  bool module_built = false;
  for (const auto& entry : std::filesystem::directory_iterator(build / "python"))
    module_built |= entry.path().filename().string().rfind("sage.", 0) == 0;
  if (!module_built) return;
  setenv("SAGE_IMPORTED_MODEL", model.c_str(), 1);
  setenv("SAGE_RECORDING", recording.c_str(), 1);
  setenv("PYTHONPATH", (build / "python").c_str(), 1);
  EXPECT_EQ(sage::test::run_python(R"PY(
import os, sage
model = sage.Model(os.environ['SAGE_IMPORTED_MODEL'])
prediction = model.infer(os.environ['SAGE_RECORDING'])
assert prediction.joint_positions.shape[1:] == (22, 3), prediction.joint_positions.shape
assert np.isfinite(prediction.joint_positions).all()
tracker = sage.Tracker(os.environ['SAGE_IMPORTED_MODEL'])
parents, offsets = tracker.skeleton()
assert offsets.shape == (22, 3), offsets.shape
for t in range(30):
    tracker.push(t / 60, [0, 0, 1.6, 0, 0, 0, 1], [0.3, 0, 1.2, 0, 0, 0, 1], [-0.3, 0, 1.2, 0, 0, 0, 1])
assert np.isfinite(tracker.body()['joint_positions']).all()
)PY"),
            0);
}

}  // namespace
