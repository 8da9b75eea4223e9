// The engine's AVX2 and AVX-512 kernels (engine/cpu_kernels.h) against LibTorch on random
// weights: the float32 linear layer, bf16 packing, and the fused DiT blocks in float32 (AVX2,
// AVX-512) and bf16 (one window and many at once); each variant this CPU runs.
#include <gtest/gtest.h>

#include "engine/cpu_kernels.h"
#include "model_test_util.h"

namespace ck = sage::engine::cpu_kernels;
using sage::test::max_abs_diff;

namespace {

ck::PackedLinearF32 pack_f32(const torch::Tensor& w, const torch::Tensor& b) {
  return ck::pack_linear_f32(w.data_ptr<float>(), b.defined() ? b.data_ptr<float>() : nullptr, w.size(0),
                             w.size(1));
}

using LinearF32 = void (*)(const float*, int64_t, const ck::PackedLinearF32&, float*, bool, int);

// The float32 linear kernels this CPU runs, by name.
std::vector<std::pair<const char*, LinearF32>> linear_kernels() {
  std::vector<std::pair<const char*, LinearF32>> out;
  if (ck::avx2::available()) out.emplace_back("avx2", ck::avx2::linear_f32);
  if (ck::float32_available()) out.emplace_back("avx512", ck::linear_f32);
  return out;
}

TEST(CpuKernels, LinearF32EqualsLibTorchForAnyRowsAndWidths) {
  if (linear_kernels().empty()) GTEST_SKIP() << "CPU without AVX2 or AVX-512";
  for (const auto& [name, linear_f32] : linear_kernels()) {
    torch::manual_seed(5);
    // 40 outputs: one full panel of 32 and a partial one; 300 rows: two row blocks and tiles
    // of every size on the way.
    for (int64_t out : {32, 40, 7}) {
      torch::Tensor w = torch::randn({out, 37}), b = torch::randn({out});
      const ck::PackedLinearF32 packed = pack_f32(w, b);
      const ck::PackedLinearF32 no_bias = pack_f32(w, {});
      for (int64_t rows : {1, 10, 13, 300}) {
        SCOPED_TRACE(std::string(name) + ": out " + std::to_string(out) + ", rows " + std::to_string(rows));
        torch::Tensor x = torch::randn({rows, 37});
        // One row more than the product's: the columns past `out` of a partial panel must not
        // be written, so that row stays as it was.
        torch::Tensor y = torch::full({rows + 1, out}, 123.0f);
        linear_f32(x.data_ptr<float>(), rows, packed, y.data_ptr<float>(), false, 2);
        EXPECT_LT(max_abs_diff(y.narrow(0, 0, rows), at::linear(x, w, b)), 1e-4);
        EXPECT_TRUE(torch::equal(y[rows], torch::full({out}, 123.0f)));
        torch::Tensor base = torch::randn({rows, out}), acc = base.clone();
        linear_f32(x.data_ptr<float>(), rows, no_bias, acc.data_ptr<float>(), true, 2);
        EXPECT_LT(max_abs_diff(acc, base + at::linear(x, w)), 1e-4);
      }
    }
  }
}

TEST(CpuKernels, Bf16PackingRoundsAsLibTorchAndLaysOutPairs) {
  torch::manual_seed(6);
  torch::Tensor w = torch::randn({64, 6}) * 3, b = torch::randn({64});
  w[0][0] = 1.00390625f;  // halfway between two bf16 values: rounds to even (1.0)
  w[1][0] = 1.01171875f;  // halfway, rounds up to even (1.015625)
  const ck::PackedLinear packed = ck::pack_linear(w.data_ptr<float>(), b.data_ptr<float>(), 64, 6);
  torch::Tensor bits = w.to(torch::kBFloat16).view(torch::kShort);
  ASSERT_EQ(packed.panels.size(), size_t(64 * 6));
  for (int64_t o = 0; o < 64; ++o)
    for (int64_t k = 0; k < 6; ++k) {
      // Panel o / 32, pair k / 2, column o % 32, member k % 2.
      const size_t at = size_t((((o / 32) * 3 + k / 2) * 32 + o % 32) * 2 + k % 2);
      ASSERT_EQ(packed.panels[at], uint16_t(bits[o][k].item<int16_t>())) << o << ", " << k;
    }
  EXPECT_EQ(packed.panels[0], 0x3f80);  // 1.0
  EXPECT_EQ(packed.panels[2], 0x3f82);  // 1.015625 (row 1, pair 0, member 0)
  EXPECT_THROW(ck::pack_linear(w.data_ptr<float>(), b.data_ptr<float>(), 40, 6), std::invalid_argument);
}

TEST(CpuKernels, SevenBitWeightsOnTheirGridGiveTheBf16Products) {
  if (!ck::bf16_available()) GTEST_SKIP() << "CPU without AVX512-BF16";
  // Each column's weights on its own grid lo + step u, u in 0..127 with both ends present, step
  // a power of two and lo -64 or -128 steps: the 7-bit codes hold them exactly, and so does
  // bf16 (7 significant bits), so the two products differ by float32 rounding only, whatever
  // the byte order and the correction by the rows' sums must get right. 40 inputs: a pair tail
  // past the row sums' 32 lanes.
  const int64_t out = 64, in = 40;
  torch::Tensor u = torch::randint(0, 128, {out, in}, torch::TensorOptions().dtype(torch::kFloat));
  u.select(1, 0).fill_(0);
  u.select(1, 1).fill_(127);
  torch::Tensor step = torch::pow(2.0, -(6 + torch::arange(out) % 4)),
                lo = -64 * step * (1 + torch::arange(out) % 2);
  torch::Tensor w = (lo.unsqueeze(1) + step.unsqueeze(1) * u).contiguous(), b = torch::randn({out});
  const ck::PackedLinearQ7 q7 = ck::pack_linear_q7(w.data_ptr<float>(), b.data_ptr<float>(), out, in);
  const ck::PackedLinear bf16 = ck::pack_linear(w.data_ptr<float>(), b.data_ptr<float>(), out, in);
  for (int64_t o = 0; o < out; ++o) {
    ASSERT_EQ(q7.scale[size_t(o)], step[o].item<float>()) << o;
    ASSERT_EQ(q7.offset[size_t(o)], lo[o].item<float>() - 128 * step[o].item<float>()) << o;
  }
  for (int64_t rows : {1, 10, 13}) {
    SCOPED_TRACE("rows " + std::to_string(rows));
    torch::Tensor x = torch::randn({rows, in}), want = torch::empty({rows, out}),
                  got = torch::empty({rows, out});
    ck::linear_bf16(x.data_ptr<float>(), rows, bf16, want.data_ptr<float>(), false, 2);
    ck::linear_q7(x.data_ptr<float>(), rows, q7, got.data_ptr<float>(), false, 2);
    EXPECT_LT(max_abs_diff(got, want), 1e-4);
    // And both are the float32 product of bf16 activations, to float32 rounding.
    EXPECT_LT(max_abs_diff(got, at::linear(x.to(torch::kBFloat16).to(torch::kFloat), w, b)), 1e-4);
  }
  // Any weights: within half a step of each column's range per weight.
  torch::Tensor any = torch::randn({32, 64});
  const ck::PackedLinearQ7 rounded = ck::pack_linear_q7(any.data_ptr<float>(), nullptr, 32, 64);
  torch::Tensor x = torch::eye(64), y = torch::empty({64, 32});
  ck::linear_q7(x.data_ptr<float>(), 64, rounded, y.data_ptr<float>(), false, 1);  // rows of W^T
  const torch::Tensor range = std::get<0>(any.max(1)) - std::get<0>(any.min(1));
  EXPECT_TRUE((y.t() - any).abs().le(range.unsqueeze(1) / 254 * 1.001 + 1e-6).all().item<bool>());
  EXPECT_THROW(ck::pack_linear_q7(w.data_ptr<float>(), nullptr, 40, in), std::invalid_argument);
}

// One DiT block in float32 LibTorch, as the kernel computes it (queries pre-scaled in qkv).
struct ReferenceBlock {
  torch::Tensor qkv_w, qkv_b, proj_w, proj_b, fc1_w, fc1_b, fc2_w, fc2_b, modulation;

  torch::Tensor forward(torch::Tensor x, int64_t heads) const {
    const int64_t B = x.size(0), T = x.size(1), W = x.size(2);
    std::vector<torch::Tensor> m = modulation.chunk(6);
    torch::Tensor h = at::layer_norm(x, {W}, m[1], m[0], 1e-6);
    torch::Tensor qkv = at::linear(h, qkv_w, qkv_b).view({B, T, 3, heads, W / heads});
    torch::Tensor parts = qkv.permute({2, 0, 3, 1, 4});
    torch::Tensor att = at::softmax(at::matmul(parts[0], parts[1].transpose(-2, -1)), -1);
    torch::Tensor y = at::matmul(att, parts[2]).transpose(1, 2).reshape({B, T, W});
    x = x + m[2] * at::linear(y, proj_w, proj_b);
    h = at::layer_norm(x, {W}, m[4], m[3], 1e-6);
    return x + m[5] * at::linear(at::gelu(at::linear(h, fc1_w, fc1_b), "tanh"), fc2_w, fc2_b);
  }
};

class FusedBlocks : public ::testing::Test {
 protected:
  static constexpr int64_t kWidth = 64, kHeads = 4, kHidden = 128, kTokens = 10;

  void SetUp() override {
    if (variants().empty()) GTEST_SKIP() << "CPU without AVX2 or AVX-512";
    torch::manual_seed(7);
    auto weight = [](int64_t out, int64_t in) { return torch::randn({out, in}) / std::sqrt(in); };
    for (int i = 0; i < 2; ++i) {
      ReferenceBlock r{
          weight(3 * kWidth, kWidth),   torch::randn({3 * kWidth}) * 0.1, weight(kWidth, kWidth),
          torch::randn({kWidth}) * 0.1, weight(kHidden, kWidth),          torch::randn({kHidden}) * 0.1,
          weight(kWidth, kHidden),      torch::randn({kWidth}) * 0.1,     torch::randn({6 * kWidth}) * 0.5};
      r.modulation.narrow(0, kWidth, kWidth).add_(1);      // 1 + scale1
      r.modulation.narrow(0, 4 * kWidth, kWidth).add_(1);  // 1 + scale2
      ck::Block k;
      auto pack = [](const torch::Tensor& w, const torch::Tensor& b) {
        return ck::pack_linear(w.data_ptr<float>(), b.data_ptr<float>(), w.size(0), w.size(1));
      };
      k.qkv = pack(r.qkv_w, r.qkv_b);
      k.proj = pack(r.proj_w, r.proj_b);
      k.fc1 = pack(r.fc1_w, r.fc1_b);
      k.fc2 = pack(r.fc2_w, r.fc2_b);
      k.modulation.emplace_back(r.modulation.data_ptr<float>(), r.modulation.data_ptr<float>() + 6 * kWidth);
      ck::BlockF32 f{pack_f32(r.qkv_w, r.qkv_b), pack_f32(r.proj_w, r.proj_b), pack_f32(r.fc1_w, r.fc1_b),
                     pack_f32(r.fc2_w, r.fc2_b), k.modulation};
      auto pack_q7 = [](const torch::Tensor& w, const torch::Tensor& b) {
        return ck::pack_linear_q7(w.data_ptr<float>(), b.data_ptr<float>(), w.size(0), w.size(1));
      };
      blocks_q7_.push_back({pack_q7(r.qkv_w, r.qkv_b), pack_q7(r.proj_w, r.proj_b), pack_q7(r.fc1_w, r.fc1_b),
                            pack_q7(r.fc2_w, r.fc2_b), k.modulation});
      reference_.push_back(r);
      blocks_.push_back(std::move(k));
      blocks_f32_.push_back(std::move(f));
    }
  }

  // The variants this CPU runs: float32 on AVX2 and on AVX-512 F, bf16 on bf16 or 7-bit
  // weights on AVX512-BF16.
  static std::vector<std::string> variants() {
    std::vector<std::string> out;
    if (ck::avx2::supports(kWidth, kHeads, kHidden)) out.push_back("avx2");
    if (ck::supports(kWidth, kHeads, kHidden, false)) out.push_back("avx512");
    if (ck::supports(kWidth, kHeads, kHidden, true)) out.insert(out.end(), {"bf16", "q7"});
    return out;
  }

  torch::Tensor run(torch::Tensor x, const std::string& variant) const {  // (B, T, W)
    torch::Tensor y = x.clone();
    float* p = y.data_ptr<float>();
    if (variant == "bf16") {
      ck::run_blocks(p, y.size(0), y.size(1), kWidth, kHeads, blocks_, 0, 2);
    } else if (variant == "q7") {
      ck::run_blocks(p, y.size(0), y.size(1), kWidth, kHeads, blocks_q7_, 0, 2);
    } else if (variant == "avx512") {
      ck::run_blocks(p, y.size(0), y.size(1), kWidth, kHeads, blocks_f32_, 0, 2);
    } else {
      ck::avx2::run_blocks(p, y.size(0), y.size(1), kWidth, kHeads, blocks_f32_, 0, 2);
    }
    return y;
  }

  std::vector<ReferenceBlock> reference_;
  std::vector<ck::Block> blocks_;
  std::vector<ck::BlockF32> blocks_f32_;
  std::vector<ck::BlockQ7> blocks_q7_;
};

TEST_F(FusedBlocks, EqualFloat32LibTorchBlocks) {
  torch::Tensor x = torch::randn({3, kTokens, kWidth});
  torch::Tensor expected = x;
  for (const auto& r : reference_) expected = r.forward(expected, kHeads);
  const double scale = expected.abs().max().item<double>();
  for (const std::string& variant : variants()) {
    SCOPED_TRACE(variant);
    torch::Tensor got = run(x, variant);
    // bf16 operands (8-bit mantissa) through two blocks: ~1% of the largest value, 7-bit weights
    // (127 steps over a column of 64) ~5%, below what a wrong head, gate or shift gives (tens of
    // percent). float32: summation order only.
    const double limit = variant == "q7" ? 8e-2 : variant == "bf16" ? 2e-2 : 1e-5;
    EXPECT_LT(max_abs_diff(got, expected) / scale, limit);
    EXPECT_GT(max_abs_diff(got, x) / scale, 0.1);  // the blocks did change x
  }
}

TEST_F(FusedBlocks, ManyWindowsAtOnceEqualOneAtATimeExactly) {
  // 31 windows of 10 tokens: 310 rows, more than one row block, a partial last tile.
  torch::Tensor x = torch::randn({31, kTokens, kWidth});
  for (const std::string& variant : variants()) {
    torch::Tensor together = run(x, variant);
    for (int64_t b = 0; b < x.size(0); ++b)
      ASSERT_TRUE(torch::equal(together[b], run(x.narrow(0, b, 1), variant)[0]))
          << variant << ", window " << b;
  }
}

}  // namespace
