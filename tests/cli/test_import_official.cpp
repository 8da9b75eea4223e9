// sage import-official end to end: the PyTorch reference networks (tests/model/reference) with
// random weights saved in the released layout, imported, then `sage infer` must reproduce the
// reference pipeline; broken releases must fail naming the file and the keys.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>

#include <nlohmann/json.hpp>

#include "io/model_file.h"
#include "io/npy.h"
#include "engine/config.h"
#include "../model/model_test_util.h"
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
)PY";

class ImportOfficial : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!sage::test::python_available()) return;
    dir_ = new sage::test::TempDir();
    // Complete (every field spelled out) for the reference, which reads no defaults.
    std::ofstream(dir_->file("tiny.json"))
        << sage::model::model_config_document(sage::test::tiny_model_config());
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

  // float32: the default bf16 products are not meant to hold 1e-4.
  auto inferred = sage_cli("-q infer --model " + file("tiny.sage") + " --input " + file("sparse.npy") +
                           " --output " + file("out.npy") + " --init-noise-sigma 0 --backend generic");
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
  auto inferred = sage_cli("-q infer --model " + file("half.sage") + " --input " + file("sparse.npy") +
                           " --output " + file("half_out.npy") + " --init-noise-sigma 0 --backend generic");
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

}  // namespace
