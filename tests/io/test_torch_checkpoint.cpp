// torch.save files written at test time by PyTorch itself must read back value for value.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cstring>
#include <fstream>
#include <sstream>

#include "io/torch_checkpoint.h"
#include "format/zip.h"
#include "sage/error.h"
#include "test_util.h"

namespace {

using sage::io::TorchValue;
using Kind = TorchValue::Kind;

// Writes the checkpoints, and every tensor of the state dict as raw C-order bytes listed in
// manifest.tsv (name, dtype, shape), the reference the reader must reproduce byte for byte.
const char* kWriter = R"PY(
import collections, os, torch
out = os.environ['SAGE_CKPT_DIR']
torch.manual_seed(0)

class Small(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(3, 4)
        self.half = torch.nn.Linear(2, 2).half()
        self.blocks = torch.nn.ModuleList([torch.nn.LayerNorm(5), torch.nn.LayerNorm(5)])
        self.register_buffer('count', torch.tensor([3, -7, 2**40], dtype=torch.int64))
        self.register_buffer('scale', torch.tensor(2.5))
        base = torch.randn(4, 6)
        self.register_buffer('base', base)
        self.register_buffer('view', base[1:, ::2])  # offset 6, strides (6, 2): shares base
        self.register_buffer('mask', torch.tensor([True, False, True]))
        self.register_buffer('bf', torch.randn(3).to(torch.bfloat16))
        self.register_buffer('empty', torch.zeros(0, 3))
        self.register_buffer('wide', torch.randn(2, 2, dtype=torch.float64))

m = Small()
with torch.no_grad():
    for p in m.parameters():
        p.normal_()
opt = torch.optim.Adam(m.lin.parameters(), lr=1e-3)
m.lin(torch.randn(2, 3)).sum().backward()
opt.step()
sd = m.state_dict()
torch.save(sd, os.path.join(out, 'state.pt'))

with open(os.path.join(out, 'manifest.tsv'), 'w') as f:
    for i, (k, v) in enumerate(sd.items()):
        raw = v.contiguous()
        data = raw.view(torch.int16) if raw.dtype == torch.bfloat16 else raw
        data.numpy().tofile(os.path.join(out, 'raw%d.bin' % i))
        f.write('%s\t%s\t%s\n' % (k, str(v.dtype).replace('torch.', ''), ','.join(map(str, v.shape))))

torch.save({'state_dict': sd, 'epoch': 7, 'optimizer': opt.state_dict(), 'best': 0.25,
            'name': 'run', 'flags': [True, None, (1, -2, 2**40, -2**40, 300, 70000)]},
           os.path.join(out, 'wrapped.pt'))
torch.save({'upper_state_dict': sd, 'lower_state_dict': collections.OrderedDict(w=torch.ones(2)),
            'decoder_state_dict': {'x': sd['lin.weight']}}, os.path.join(out, 'nested.pt'))
torch.save(sd, os.path.join(out, 'legacy.pt'), _use_new_zipfile_serialization=False)
)PY";

class TorchCheckpoint : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!sage::test::python_available()) return;
    dir_ = new sage::test::TempDir();
    setenv("SAGE_CKPT_DIR", dir_->path().c_str(), 1);
    written_ = sage::test::run_python(kWriter) == 0;
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  void SetUp() override {
    SKIP_WITHOUT_PYTHON();
    ASSERT_TRUE(written_) << "the Python checkpoint writer failed";
  }
  static std::string file(const std::string& name) { return dir_->file(name); }

  struct Expected {
    std::string name, dtype;
    std::vector<int64_t> shape;
    std::string bytes;
  };
  static std::vector<Expected> manifest() {
    std::vector<Expected> out;
    std::ifstream in(file("manifest.tsv"));
    std::string line;
    while (std::getline(in, line)) {
      Expected e;
      std::istringstream fields(line);
      std::string shape;
      std::getline(fields, e.name, '\t');
      std::getline(fields, e.dtype, '\t');
      std::getline(fields, shape, '\t');
      std::istringstream dims(shape);
      for (std::string d; std::getline(dims, d, ',');) e.shape.push_back(std::stoll(d));
      e.bytes = sage::test::read_bytes(file("raw" + std::to_string(out.size()) + ".bin"));
      out.push_back(std::move(e));
    }
    return out;
  }
  static void expect_matches_manifest(const sage::io::StateDict& sd) {
    auto expected = manifest();
    ASSERT_EQ(sd.size(), expected.size());
    for (size_t i = 0; i < sd.size(); ++i) {
      const auto& [name, t] = sd[i];
      SCOPED_TRACE(name);
      EXPECT_EQ(name, expected[i].name);
      std::string dtype = c10::toString(t.scalar_type());
      std::string want = expected[i].dtype;
      // torch dtype names vs ATen scalar type names
      const std::map<std::string, std::string> aten = {{"float32", "Float"},     {"float16", "Half"},
                                                       {"int64", "Long"},        {"bool", "Bool"},
                                                       {"bfloat16", "BFloat16"}, {"float64", "Double"}};
      EXPECT_EQ(dtype, aten.at(want));
      EXPECT_EQ(t.sizes().vec(), expected[i].shape);
      at::Tensor c = t.contiguous();
      ASSERT_EQ(size_t(c.nbytes()), expected[i].bytes.size());
      if (c.nbytes() > 0) {  // an empty tensor's data pointer is null, which memcmp may not take
        EXPECT_EQ(std::memcmp(c.data_ptr(), expected[i].bytes.data(), c.nbytes()), 0);
      }
    }
  }

  static sage::test::TempDir* dir_;
  static bool written_;
};
sage::test::TempDir* TorchCheckpoint::dir_ = nullptr;
bool TorchCheckpoint::written_ = false;

const at::Tensor& tensor_named(const sage::io::StateDict& sd, const std::string& name) {
  for (const auto& [k, v] : sd)
    if (k == name) return v;
  throw std::runtime_error("no tensor " + name);
}

TEST_F(TorchCheckpoint, StateDictReproducesEveryValue) {
  auto root = sage::io::load_torch_checkpoint(file("state.pt"));
  auto sd = sage::io::find_state_dict(*root, "state.pt");
  expect_matches_manifest(sd);
  // The view keeps its offset and strides over the storage it shares with `base`.
  const auto& view = tensor_named(sd, "view");
  const auto& base = tensor_named(sd, "base");
  EXPECT_TRUE(view.is_alias_of(base));
  EXPECT_EQ(view.storage_offset(), 6);
  EXPECT_EQ(view.strides().vec(), (std::vector<int64_t>{6, 2}));
  EXPECT_TRUE(torch::equal(view, base.slice(0, 1).slice(1, 0, 6, 2)));
  EXPECT_EQ(tensor_named(sd, "scale").dim(), 0);
  EXPECT_EQ(tensor_named(sd, "count")[2].item<int64_t>(), int64_t(1) << 40);
  // OrderedDict's `_metadata` attribute, set by BUILD, is kept as the dict's state.
  ASSERT_TRUE(root->state);
  const TorchValue* metadata = root->state->find("_metadata");
  ASSERT_NE(metadata, nullptr);
  ASSERT_NE(metadata->find("blocks.0"), nullptr);
  EXPECT_EQ(metadata->find("blocks.0")->find("version")->integer, 1);
}

TEST_F(TorchCheckpoint, WrappedStateDictAndExtras) {
  auto root = sage::io::load_torch_checkpoint(file("wrapped.pt"));
  expect_matches_manifest(sage::io::find_state_dict(*root, "wrapped.pt"));
  ASSERT_NE(root->find("epoch"), nullptr);
  EXPECT_EQ(root->find("epoch")->integer, 7);
  EXPECT_EQ(root->find("best")->kind, Kind::Float);
  EXPECT_DOUBLE_EQ(root->find("best")->real, 0.25);
  EXPECT_EQ(root->find("name")->text, "run");
  const TorchValue* flags = root->find("flags");
  ASSERT_EQ(flags->kind, Kind::List);
  ASSERT_EQ(flags->items.size(), 3u);
  EXPECT_TRUE(flags->items[0]->boolean);
  EXPECT_EQ(flags->items[1]->kind, Kind::None);
  const auto& ints = flags->items[2]->items;
  std::vector<int64_t> got;
  for (const auto& v : ints) got.push_back(v->integer);
  EXPECT_EQ(got, (std::vector<int64_t>{1, -2, int64_t(1) << 40, -(int64_t(1) << 40), 300, 70000}));
  // Optimizer state: int keys and tensors nested two levels down.
  const TorchValue* opt = root->find("optimizer");
  ASSERT_NE(opt, nullptr);
  const TorchValue* state = opt->find("state");
  ASSERT_NE(state, nullptr);
  ASSERT_EQ(state->entries.size(), 2u);
  EXPECT_EQ(state->entries[0].first->integer, 0);
  const TorchValue* exp_avg = state->entries[0].second->find("exp_avg");
  ASSERT_NE(exp_avg, nullptr);
  EXPECT_EQ(exp_avg->tensor.sizes().vec(), (std::vector<int64_t>{4, 3}));
  EXPECT_NEAR(opt->find("param_groups")->items[0]->find("lr")->real, 1e-3, 1e-15);
}

TEST_F(TorchCheckpoint, NestedStateDictsByKey) {
  auto root = sage::io::load_torch_checkpoint(file("nested.pt"));
  expect_matches_manifest(sage::io::find_state_dict(*root, "nested.pt", {"upper_state_dict"}));
  auto lower = sage::io::find_state_dict(*root, "nested.pt", {"lower_state_dict"});
  ASSERT_EQ(lower.size(), 1u);
  EXPECT_EQ(lower[0].first, "w");
  EXPECT_TRUE(torch::equal(lower[0].second, torch::ones({2})));
  // Tensors shared between state dicts share storage here too.
  auto upper = sage::io::find_state_dict(*root, "nested.pt", {"upper_state_dict"});
  auto dec = sage::io::find_state_dict(*root, "nested.pt", {"decoder_state_dict"});
  EXPECT_TRUE(dec[0].second.is_alias_of(tensor_named(upper, "lin.weight")));
}

void expect_error(const std::function<void()>& f, const std::vector<std::string>& parts) {
  try {
    f();
    ADD_FAILURE() << "no sage::Error thrown";
  } catch (const sage::Error& e) {
    for (const auto& p : parts) EXPECT_NE(std::string(e.what()).find(p), std::string::npos) << e.what();
  }
}

TEST_F(TorchCheckpoint, StateDictErrorsNameTheKey) {
  auto root = sage::io::load_torch_checkpoint(file("wrapped.pt"));
  expect_error([&] { sage::io::find_state_dict(*root, "wrapped.pt", {"model"}); },
               {"wrapped.pt", "'model'", "'state_dict'", "'epoch'"});
  expect_error([&] { sage::io::find_state_dict(*root, "wrapped.pt", {"flags"}); },
               {"wrapped.pt[flags]", "expected a state dict", "list"});
  expect_error([&] { sage::io::as_state_dict(*root->find("optimizer"), "wrapped.pt[optimizer]"); },
               {"wrapped.pt[optimizer]"});
}

TEST_F(TorchCheckpoint, BadFilesFailClearly) {
  expect_error([&] { sage::io::load_torch_checkpoint(file("absent.pt")); }, {"absent.pt", "no such file"});
  sage::test::write_bytes(file("text.pt"), "just some text, not a checkpoint");
  expect_error([&] { sage::io::load_torch_checkpoint(file("text.pt")); },
               {"text.pt", "not a PyTorch checkpoint"});
  expect_error([&] { sage::io::load_torch_checkpoint(file("legacy.pt")); }, {"legacy.pt", "legacy"});
  std::string good = sage::test::read_bytes(file("state.pt"));
  sage::test::write_bytes(file("truncated.pt"), good.substr(0, good.size() / 2));
  expect_error([&] { sage::io::load_torch_checkpoint(file("truncated.pt")); }, {"truncated.pt"});

  sage::format::ZipWriter no_pickle;
  no_pickle.add("archive/version", "3\n");
  expect_error([&] { sage::io::parse_torch_checkpoint(no_pickle.finish(), "nopickle.pt"); },
               {"nopickle.pt", "data.pkl"});
}

// Rewrites state.pt with one entry changed (the archive folder renamed too: any name works).
std::string rewritten(const std::string& path, const std::string& entry_suffix,
                      const std::function<std::string(std::string)>& change) {
  sage::format::ZipReader zip(path);
  sage::format::ZipWriter out;
  for (const auto& name : zip.names()) {
    std::string renamed = "other_name" + name.substr(name.find('/'));
    std::string data = zip.read(name);
    if (renamed.size() >= entry_suffix.size() &&
        renamed.compare(renamed.size() - entry_suffix.size(), std::string::npos, entry_suffix) == 0)
      data = change(data);
    out.add(renamed, data);
  }
  return out.finish();
}

TEST_F(TorchCheckpoint, CorruptArchivesFailClearly) {
  auto same = rewritten(file("state.pt"), "/version", [](std::string s) { return s; });
  EXPECT_EQ(
      sage::io::as_state_dict(*sage::io::parse_torch_checkpoint(same, "renamed.pt"), "renamed.pt").size(),
      manifest().size());
  auto short_pickle =
      rewritten(file("state.pt"), "/data.pkl", [](std::string s) { return s.substr(0, s.size() / 2); });
  expect_error([&] { sage::io::parse_torch_checkpoint(short_pickle, "cut.pt"); },
               {"cut.pt", "truncated pickle"});
  auto bad_opcode = rewritten(file("state.pt"), "/data.pkl", [](std::string s) {
    s[2] = '\xff';
    return s;
  });
  expect_error([&] { sage::io::parse_torch_checkpoint(bad_opcode, "op.pt"); }, {"op.pt", "opcode 0xff"});
  auto short_storage = rewritten(file("state.pt"), "/data/0", [](std::string s) { return s.substr(0, 4); });
  expect_error([&] { sage::io::parse_torch_checkpoint(short_storage, "storage.pt"); },
               {"storage.pt", "data/0", "holds 4 bytes"});
  sage::format::ZipReader zip(file("state.pt"));
  sage::format::ZipWriter with_order;
  for (const auto& name : zip.names()) with_order.add(name, zip.read(name));
  with_order.add(zip.names()[0].substr(0, zip.names()[0].find('/')) + "/byteorder", "big");
  expect_error([&] { sage::io::parse_torch_checkpoint(with_order.finish(), "big.pt"); }, {"big.pt", "big"});
}

// A hand-written pickle: one float tensor of `size` elements at `offset` over a 4-float storage.
std::string binunicode(const std::string& text) {
  std::string op = "X";
  for (int i = 0; i < 4; ++i) op += char((text.size() >> (8 * i)) & 0xff);
  return op + text;
}

std::string checkpoint_of_pickle(const std::string& pkl) {
  float values[4] = {1.5f, -2.f, 3.25f, 4.f};
  sage::format::ZipWriter zip;
  zip.add("hand/data.pkl", pkl);
  zip.add("hand/data/0", std::string(reinterpret_cast<const char*>(values), sizeof values));
  zip.add("hand/version", "3\n");
  return zip.finish();
}

// The pickle of `_rebuild_tensor_v2(<4-float storage>, offset, size, stride, False, ())`.
std::string tensor_pickle(const std::string& offset, const std::string& size, const std::string& stride) {
  std::string pkl = "ctorch._utils\n_rebuild_tensor_v2\n((";  // GLOBAL, MARKs
  pkl += binunicode("storage") + "ctorch\nFloatStorage\n" + binunicode("0") + binunicode("cpu");
  pkl += "K\x04tQ";                                 // numel 4, TUPLE, BINPERSID
  return pkl + offset + size + stride + "\x89)tR";  // requires_grad, hooks, TUPLE, REDUCE
}

std::string one_tensor_checkpoint(int offset, int size) {
  return checkpoint_of_pickle("\x80\x02" +
                              tensor_pickle("K" + std::string(1, char(offset)),
                                            "K" + std::string(1, char(size)) + "\x85", "K\x01\x85") +
                              ".");
}

TEST(TorchCheckpointPickle, TensorViewsStayInsideTheirStorage) {
  auto inside = sage::io::parse_torch_checkpoint(one_tensor_checkpoint(2, 2), "hand.pt");
  ASSERT_EQ(inside->kind, Kind::Tensor);
  EXPECT_TRUE(torch::equal(inside->tensor, torch::tensor({3.25f, 4.f})));
  expect_error([] { sage::io::parse_torch_checkpoint(one_tensor_checkpoint(3, 2), "hand.pt"); },
               {"hand.pt", "outside its storage of 4 elements"});
  expect_error([] { sage::io::parse_torch_checkpoint(one_tensor_checkpoint(4, 1), "hand.pt"); },
               {"hand.pt", "outside its storage"});
}

// A pickle nesting 100,000 tuples (the issue's 100 KB file) is refused at the bound Python's own
// pickler keeps; 1,000 levels still load.
TEST(TorchCheckpointPickle, NestingIsBounded) {
  auto nested = [](size_t levels) {
    return checkpoint_of_pickle("\x80\x02]" + std::string(levels, '\x85') + ".");
  };
  expect_error([&] { sage::io::parse_torch_checkpoint(nested(100000), "deep.pt"); },
               {"deep.pt: pickle nests deeper than 1000 levels", "data.pkl offset 1002"});
  auto deepest = sage::io::parse_torch_checkpoint(nested(999), "deep.pt");
  EXPECT_EQ(deepest->depth, 1000u);
}

// Freeing a tree is iterative: a chain a million values deep would overflow the stack otherwise.
TEST(TorchCheckpointPickle, DeepTreesAreFreedIteratively) {
  auto root = std::make_shared<TorchValue>();
  TorchValue* last = root.get();
  for (int i = 0; i < 1000000; ++i) {
    last->items.push_back(std::make_shared<TorchValue>());
    last = last->items.back().get();
  }
  root.reset();
  SUCCEED();
}

std::string long1(int64_t v) {
  std::string op = "\x8a\x08";
  for (int i = 0; i < 8; ++i) op += char((uint64_t(v) >> (8 * i)) & 0xff);
  return op;
}

// A tensor of size (2^40, 2^40) over a 4-float storage (strides 0) is no numel overflow deep in
// LibTorch: the state dict names the file and the tensor.
TEST(TorchCheckpointPickle, TensorsTooLargeAreNamed) {
  const std::string huge = long1(int64_t(1) << 40);
  const std::string pkl =
      "\x80\x02}(" + binunicode("small") +
      tensor_pickle(std::string("K\x00", 2), "K\x02\x85", std::string("K\x00\x85", 3)) + binunicode("big") +
      tensor_pickle(std::string("K\x00", 2), huge + huge + "\x86", std::string("K\x00K\x00\x86", 5)) + "u.";
  auto root = sage::io::parse_torch_checkpoint(checkpoint_of_pickle(pkl), "huge.pt");
  ASSERT_EQ(root->kind, Kind::Dict);
  EXPECT_TRUE(torch::equal(root->find("small")->tensor, torch::tensor({1.5f, 1.5f})));
  expect_error(
      [&] { sage::io::find_state_dict(*root, "huge.pt"); },
      {"huge.pt[big]: tensor of size [1099511627776, 1099511627776] has more than 536870912 elements"});
}

}  // namespace
