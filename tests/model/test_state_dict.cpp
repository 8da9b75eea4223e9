// State dicts of LibTorch modules: PyTorch's names and order, and the strict loader.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "io/torch_checkpoint.h"
#include "model/state_dict.h"
#include "sage/error.h"
#include "test_util.h"

namespace {

// Mirrors the Python module of the parity test below: a buffer registered between children.
struct TinyImpl : torch::nn::Module {
  TinyImpl() {
    lin = register_module("lin", torch::nn::Linear(3, 4));
    count = register_buffer("count", torch::zeros({2}, torch::kLong));
    blocks = register_module("blocks",
                             torch::nn::ModuleList(torch::nn::LayerNorm(torch::nn::LayerNormOptions({4})),
                                                   torch::nn::Linear(4, 2)));
    scale = register_parameter("scale", torch::ones({}));
  }
  torch::Tensor forward(const torch::Tensor& x) {
    auto h = blocks[0]->as<torch::nn::LayerNorm>()->forward(lin(x));
    return blocks[1]->as<torch::nn::Linear>()->forward(h) * scale + count.sum().to(torch::kFloat);
  }
  torch::nn::Linear lin{nullptr};
  torch::nn::ModuleList blocks{nullptr};
  torch::Tensor count, scale;
};
TORCH_MODULE(Tiny);

std::vector<std::string> names(const sage::model::NamedTensors& tensors) {
  std::vector<std::string> out;
  for (const auto& t : tensors) out.push_back(t.first);
  return out;
}

using sage::test::error_of;

TEST(StateDict, NamesAndOrderFollowPyTorch) {
  Tiny tiny;
  // PyTorch: the module's own parameters, then its buffers, then each child in turn.
  EXPECT_EQ(names(sage::model::named_state(*tiny)),
            (std::vector<std::string>{"scale", "count", "lin.weight", "lin.bias", "blocks.0.weight",
                                      "blocks.0.bias", "blocks.1.weight", "blocks.1.bias"}));
  // The tensors are the module's own.
  EXPECT_TRUE(sage::model::named_state(*tiny)[2].second.is_same(tiny->lin->weight));
}

TEST(StateDict, LoadCopiesAndConverts) {
  Tiny source, target;
  auto values = sage::model::named_state(*source);
  for (auto& [name, t] : values) t = t.to(torch::kDouble) + 1;  // other dtype, other values
  auto before = target->lin->weight.data_ptr();
  sage::model::load_state_dict(*target, values, "src.pt");
  EXPECT_EQ(target->lin->weight.data_ptr(), before);  // copied in place
  EXPECT_EQ(target->lin->weight.scalar_type(), torch::kFloat);
  EXPECT_EQ(target->count.scalar_type(), torch::kLong);
  EXPECT_TRUE(torch::allclose(target->lin->weight, source->lin->weight + 1));
  EXPECT_TRUE(torch::equal(target->count, torch::ones({2}, torch::kLong)));
  EXPECT_TRUE(target->lin->weight.requires_grad());
}

TEST(StateDict, MismatchesAreReportedTogether) {
  Tiny target;
  auto values = sage::model::named_state(*Tiny());
  values.erase(values.begin() + 2);                       // lin.weight missing
  values.emplace_back("extra.weight", torch::ones({1}));  // unexpected
  values[0].second = torch::ones({2, 2});                 // scale mis-shaped
  auto before = target->lin->bias.clone();
  std::string e = error_of([&] { sage::model::load_state_dict(*target, values, "ckpt/best.pth.tar"); });
  for (const char* part :
       {"ckpt/best.pth.tar", "1 missing key (lin.weight)", "1 unexpected key (extra.weight)",
        "1 mis-shaped key (scale: file [2, 2], model [])"})
    EXPECT_NE(e.find(part), std::string::npos) << part << " not in: " << e;
  EXPECT_TRUE(torch::equal(target->lin->bias, before)) << "nothing may be copied on error";

  std::string many = error_of([&] { sage::model::load_state_dict(*target, {}, "empty.pt"); });
  EXPECT_NE(many.find("8 missing keys (scale, count, lin.weight, lin.bias, blocks.0.weight, ...)"),
            std::string::npos)
      << many;
}

// A network of another depth takes the tensors both have: fewer blocks than the file drop its
// last ones, more keep their own; any shared name of another shape copies nothing.
struct StackImpl : torch::nn::Module {
  StackImpl(int64_t depth, int64_t width) {
    embed = register_module("embed", torch::nn::Linear(3, width));
    blocks = register_module("blocks", torch::nn::ModuleList());
    for (int64_t b = 0; b < depth; ++b) blocks->push_back(torch::nn::Linear(width, width));
  }
  torch::Tensor block_weight(size_t b) const { return blocks->ptr<torch::nn::LinearImpl>(b)->weight; }
  torch::nn::Linear embed{nullptr};
  torch::nn::ModuleList blocks{nullptr};
};
TORCH_MODULE(Stack);

TEST(StateDict, SharedStateTakesTheBlocksBothHave) {
  Stack deep(3, 4);
  const auto values = sage::model::named_state(*deep);
  Stack shallow(2, 4);
  EXPECT_EQ(sage::model::load_shared_state(*shallow, values), 6);  // embed, blocks.0-1
  EXPECT_TRUE(torch::equal(shallow->embed->weight, deep->embed->weight));
  EXPECT_TRUE(torch::equal(shallow->block_weight(1), deep->block_weight(1)));

  Stack deeper(4, 4);
  const torch::Tensor own = deeper->block_weight(3).clone();
  EXPECT_EQ(sage::model::load_shared_state(*deeper, values), 8);
  EXPECT_TRUE(torch::equal(deeper->block_weight(2), deep->block_weight(2)));
  EXPECT_TRUE(torch::equal(deeper->block_weight(3), own)) << "a block the file lacks keeps its values";

  Stack wider(2, 8);
  const torch::Tensor before = wider->embed->weight.clone();
  EXPECT_EQ(sage::model::load_shared_state(*wider, values), 0);
  EXPECT_TRUE(torch::equal(wider->embed->weight, before)) << "a width change copies nothing";
}

// A PyTorch module with the same structure saved by torch.save, loaded by our reader into the
// LibTorch module: same outputs.
TEST(StateDict, TorchSaveParity) {
  SKIP_WITHOUT_PYTHON();
  sage::test::TempDir dir;
  ASSERT_EQ(sage::test::run_python(R"PY(
import torch
torch.manual_seed(3)
class Tiny(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(3, 4)
        self.register_buffer('count', torch.tensor([2, -1]))
        self.blocks = torch.nn.ModuleList([torch.nn.LayerNorm(4), torch.nn.Linear(4, 2)])
        self.scale = torch.nn.Parameter(torch.tensor(1.5))
    def forward(self, x):
        return self.blocks[1](self.blocks[0](self.lin(x))) * self.scale + self.count.sum()
m = Tiny()
with torch.no_grad():
    for p in m.parameters(): p.normal_()
x = torch.linspace(-1, 1, 15).reshape(5, 3)
torch.save({'state_dict': m.state_dict(), 'x': x, 'y': m(x).detach()}, ')PY" +
                                   dir.file("tiny.pt") + "')"),
            0);
  auto root = sage::io::load_torch_checkpoint(dir.file("tiny.pt"));
  Tiny tiny;
  sage::model::load_state_dict(*tiny, sage::io::find_state_dict(*root, dir.file("tiny.pt")),
                               dir.file("tiny.pt"));
  torch::NoGradGuard no_grad;
  auto y = tiny->forward(root->find("x")->tensor);
  EXPECT_TRUE(torch::allclose(y, root->find("y")->tensor, 1e-6, 1e-6)) << y << root->find("y")->tensor;
}

}  // namespace
