// The project's model file: exact float32 round trip, float16 storage, order, version checks.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "io/model_file.h"
#include "io/npy.h"
#include "format/zip.h"
#include "sage/error.h"
#include "test_util.h"

namespace {

sage::io::ModelFile sample_model() {
  sage::io::ModelFile m;
  m.config_json = R"({"name": "tiny", "window": 20})";
  m.meta_json = R"({"source": "test"})";
  m.tensors = {{"zeta.weight", torch::randn({4, 3})},
               {"alpha.bias", torch::randn({3}) * 100},
               {"alpha.count", torch::tensor({5, -1}, torch::kLong)},
               {"mid.scale", torch::scalar_tensor(0.125)}};
  m.tensors[3].second = m.tensors[3].second.to(torch::kFloat);
  return m;
}

using sage::test::error_of;

TEST(ModelFile, Float32RoundTripIsExactAndKeepsOrder) {
  sage::test::TempDir dir;
  auto model = sample_model();
  sage::io::save_model_file(dir.file("m.sage"), model);
  EXPECT_TRUE(sage::io::is_model_file(dir.file("m.sage")));
  auto back = sage::io::load_model_file(dir.file("m.sage"));
  EXPECT_EQ(back.config_json, model.config_json);
  EXPECT_EQ(back.meta_json, model.meta_json);
  ASSERT_EQ(back.tensors.size(), model.tensors.size());
  for (size_t i = 0; i < model.tensors.size(); ++i) {
    EXPECT_EQ(back.tensors[i].first, model.tensors[i].first);
    EXPECT_EQ(back.tensors[i].second.scalar_type(), model.tensors[i].second.scalar_type());
    EXPECT_TRUE(torch::equal(back.tensors[i].second, model.tensors[i].second)) << model.tensors[i].first;
  }
}

TEST(ModelFile, HalfPrecisionLoadsBackAsFloat32) {
  sage::test::TempDir dir;
  auto model = sample_model();
  sage::io::save_model_file(dir.file("full.sage"), model);
  sage::io::save_model_file(dir.file("half.sage"), model, /*half_precision=*/true);
  EXPECT_LT(std::filesystem::file_size(dir.file("half.sage")),
            std::filesystem::file_size(dir.file("full.sage")));
  auto back = sage::io::load_model_file(dir.file("half.sage"));
  ASSERT_EQ(back.tensors.size(), model.tensors.size());
  for (size_t i = 0; i < model.tensors.size(); ++i) {
    const auto& want = model.tensors[i].second;
    const auto& got = back.tensors[i].second;
    EXPECT_EQ(got.scalar_type(), want.scalar_type()) << model.tensors[i].first;
    if (want.is_floating_point()) {
      EXPECT_TRUE(torch::allclose(got, want, /*rtol=*/1e-3, /*atol=*/1e-4)) << model.tensors[i].first;
    } else {
      EXPECT_TRUE(torch::equal(got, want));
    }
  }
  auto big = model;
  big.tensors[0].second[0][0] = 1e6f;
  std::string e = error_of([&] { sage::io::save_model_file(dir.file("big.sage"), big, true); });
  EXPECT_NE(e.find("zeta.weight"), std::string::npos) << e;
  EXPECT_NE(e.find("float16 range"), std::string::npos) << e;
}

TEST(ModelFile, NumpyReadsIt) {
  SKIP_WITHOUT_PYTHON();
  sage::test::TempDir dir;
  sage::io::save_model_file(dir.file("m.sage"), sample_model());
  EXPECT_EQ(sage::test::run_python("z = np.load('" + dir.file("m.sage") +
                                   "')\n"
                                   "assert str(z['format']) == 'sage-model', z['format']\n"
                                   "assert int(z['format_version']) == 1\n"
                                   "assert z['alpha.count'].tolist() == [5, -1]\n"
                                   "assert z['zeta.weight'].shape == (4, 3)\n"),
            0);
}

TEST(ModelFile, WrongFilesAreRejected) {
  sage::test::TempDir dir;
  auto model = sample_model();
  // A future format version.
  sage::format::ZipWriter zip;
  zip.add("format.npy", sage::io::serialize_npy_string("sage-model"));
  zip.add("format_version.npy", sage::io::serialize_npy(torch::scalar_tensor(2, torch::kLong)));
  zip.add("config.npy", sage::io::serialize_npy_string("{}"));
  zip.write(dir.file("v2.sage"));
  std::string e = error_of([&] { sage::io::load_model_file(dir.file("v2.sage")); });
  EXPECT_NE(e.find("model file " + dir.file("v2.sage") + " has format version 2, this build reads 1"),
            std::string::npos)
      << e;
  // An ordinary npz.
  sage::io::write_npz(dir.file("plain.npz"), {{"x", torch::ones({2})}});
  EXPECT_FALSE(sage::io::is_model_file(dir.file("plain.npz")));
  e = error_of([&] { sage::io::load_model_file(dir.file("plain.npz")); });
  EXPECT_NE(e.find("not a sage model file"), std::string::npos) << e;
  e = error_of([&] { sage::io::load_model_file(dir.file("absent.sage")); });
  EXPECT_NE(e.find("absent.sage"), std::string::npos) << e;
  EXPECT_FALSE(sage::io::is_model_file(dir.file("absent.sage")));
  // Tensor names that would overwrite the header entries.
  model.tensors.emplace_back("config", torch::ones({1}));
  e = error_of([&] { sage::io::save_model_file(dir.file("clash.sage"), model); });
  EXPECT_NE(e.find("[config]"), std::string::npos) << e;
}

}  // namespace
