// Every registered backend (engine/backend.h) against the generic one on tiny shapes, quick
// under qemu (scripts/arm64.sh): its linear layer and its DiT block stack (fused, or op by op on
// its linear layers). A backend this build or CPU cannot run is skipped by name. On x86 the
// networks on every backend are also checked against LibTorch (tests/engine/).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <ostream>
#include <set>
#include <string>
#include <vector>

#include "engine/backend.h"
#include "engine/networks.h"
#include "engine/ops.h"
#include "random_dit.h"
#include "sage/error.h"
#include "sage/sage.h"

namespace en = sage::engine;

namespace sage::engine {
// Test lists and failures show a backend by its name.
void PrintTo(Backend backend, std::ostream* out) { *out << backend_name(backend); }
}  // namespace sage::engine

namespace {

using sage::test::normal;

double max_abs_diff(const std::vector<float>& a, const std::vector<float>& b) {
  double worst = 0;
  for (size_t i = 0; i < a.size(); ++i) worst = std::max(worst, double(std::fabs(a[i] - b[i])));
  return worst;
}

double max_abs(const std::vector<float>& a) {
  double top = 0;
  for (float v : a) top = std::max(top, double(std::fabs(v)));
  return top;
}

class EveryBackend : public ::testing::TestWithParam<en::Backend> {
 protected:
  void SetUp() override {
    const en::BackendTable& t = en::backend_table(GetParam());
    if (!t.available()) GTEST_SKIP() << t.name << ": this build or CPU lacks " << t.needs;
  }
  // Float32 products differ from generic's by rounding; bf16 ones by their 8-bit mantissa and
  // 7-bit weights by their 127 steps over each column's range, relative to the largest
  // magnitude of the result.
  double limit(double scale) const {
    switch (GetParam()) {
      case en::Backend::Avx512Bf16: return 3e-2 * scale;
      case en::Backend::Avx512Q7: return 3e-2 * scale;
      default: return 1e-4;
    }
  }
};

TEST_P(EveryBackend, LinearEqualsGeneric) {
  // Outputs under, at and past one panel of every backend; rows under and past a tile; whole
  // panels of an even input width (avx512-bf16's bf16 layout).
  uint32_t seed = 1;
  for (int64_t out : {5, 16, 37, 64})
    for (int64_t in : {7, 33, 34})
      for (bool bias : {true, false}) {
        const std::vector<float> w = normal(size_t(out * in), seed++), b = normal(size_t(out), seed++);
        const en::Linear mine(w.data(), bias ? b.data() : nullptr, out, in, GetParam());
        const en::Linear generic(w.data(), bias ? b.data() : nullptr, out, in, en::Backend::Generic);
        for (int64_t rows : {1, 4, 13})
          for (bool accumulate : {false, true}) {
            SCOPED_TRACE("out " + std::to_string(out) + ", in " + std::to_string(in) + ", rows " +
                         std::to_string(rows) + (bias ? "" : ", no bias") +
                         (accumulate ? ", accumulate" : ""));
            const std::vector<float> x = normal(size_t(rows * in), seed++);
            // One row more than the product's: it must stay as it was.
            std::vector<float> want = normal(size_t((rows + 1) * out), seed++), got = want;
            const std::vector<float> before = want;
            generic.apply(x.data(), rows, want.data(), accumulate, 1);
            mine.apply(x.data(), rows, got.data(), accumulate, 1);
            EXPECT_LT(max_abs_diff(got, want), limit(max_abs(want)));
            EXPECT_TRUE(std::equal(got.end() - out, got.end(), before.end() - out));
          }
      }
}

TEST_P(EveryBackend, DitStackEqualsGeneric) {
  // The smallest shape every fused stack takes: widths of one 32-column panel, heads of 16.
  const en::DitShape shape{32, 2, 64};
  const int64_t W = shape.width, layers = 2, steps = 2, batch = 2, tokens = 3;
  std::vector<std::vector<float>> storage;
  const auto blocks = sage::test::random_dit_blocks(shape, layers, steps, storage);
  uint32_t seed = 1000;  // the inputs' draws, after the weights'
  const en::DitStack mine(shape, blocks, GetParam()), generic(shape, blocks, en::Backend::Generic);
  for (size_t step = 0; step < size_t(steps); ++step) {
    std::vector<float> want = normal(size_t(batch * tokens * W), seed++), got = want;
    generic.run(want.data(), batch, tokens, step, 1);
    mine.run(got.data(), batch, tokens, step, 1);
    EXPECT_LT(max_abs_diff(got, want), limit(max_abs(want))) << "step " << step;
  }
}

INSTANTIATE_TEST_SUITE_P(Backends, EveryBackend, ::testing::ValuesIn(en::registered_backends()),
                         [](const ::testing::TestParamInfo<en::Backend>& info) {
                           std::string name = en::backend_name(info.param);
                           std::replace(name.begin(), name.end(), '-', '_');
                           return name;
                         });

// The registry's table is the one list of names: resolve_backend, the CLI's and Python's
// choices, and the C API's numbers (sage.h) all read it.
TEST(Backends, OneTableNamesThemForEveryInterface) {
  std::set<std::string> names;
  std::set<int32_t> values;
  std::vector<std::string> choices{"auto"};
  for (en::Backend b : en::registered_backends()) {
    const en::BackendTable& t = en::backend_table(b);
    EXPECT_EQ(t.id, b);
    EXPECT_TRUE(names.insert(t.name).second) << t.name;
    EXPECT_TRUE(values.insert(t.c_value).second) << t.name;
    EXPECT_STREQ(en::backend_name_of_c_value(t.c_value), t.name);
    choices.push_back(t.name);
    if (t.available()) {
      EXPECT_EQ(en::resolve_backend(t.name, "x"), b);
    } else {
      EXPECT_THROW(en::resolve_backend(t.name, "x"), sage::Error) << t.name;
    }
  }
  EXPECT_EQ(en::backend_choices(), choices);
  EXPECT_EQ(en::backend_choices_listed(), "auto, generic, avx2, avx512, avx512-bf16, neon or avx512-q7");
  EXPECT_STREQ(en::backend_name_of_c_value(SAGE_BACKEND_AUTO), "auto");
  EXPECT_STREQ(en::backend_name_of_c_value(SAGE_BACKEND_GENERIC), "generic");
  EXPECT_STREQ(en::backend_name_of_c_value(SAGE_BACKEND_AVX2), "avx2");
  EXPECT_STREQ(en::backend_name_of_c_value(SAGE_BACKEND_AVX512), "avx512");
  EXPECT_STREQ(en::backend_name_of_c_value(SAGE_BACKEND_AVX512_BF16), "avx512-bf16");
  EXPECT_STREQ(en::backend_name_of_c_value(SAGE_BACKEND_NEON), "neon");
  EXPECT_STREQ(en::backend_name_of_c_value(SAGE_BACKEND_AVX512_Q7), "avx512-q7");
  EXPECT_EQ(en::backend_name_of_c_value(9), nullptr);
  EXPECT_EQ(en::backend_c_values_listed(),
            "0 (auto), 1 (generic), 2 (avx512), 3 (avx512-bf16), 4 (avx2), 5 (neon) or 6 (avx512-q7)");
}

// "auto" takes the fastest backend that keeps the model's weights, never one that quantises
// them (avx512-q7), even where that one is available and faster.
TEST(Backends, AutoNeverQuantisesTheWeights) {
  const en::Backend best = en::best_backend();
  EXPECT_TRUE(en::backend_table(best).exact) << en::backend_name(best);
  EXPECT_FALSE(en::backend_table(en::Backend::Avx512Q7).exact);
  EXPECT_EQ(en::resolve_backend("auto", "x"), best);
  for (en::Backend b : en::available_backends()) {
    if (en::backend_table(b).exact) {
      EXPECT_LE(int(b), int(best)) << en::backend_name(b);
    }
  }
  if (en::backend_available(en::Backend::Avx512Bf16)) {
    EXPECT_EQ(best, en::Backend::Avx512Bf16);
  }
}

}  // namespace
