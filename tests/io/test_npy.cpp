// npy / npz: round trips for every dtype and shape, files written by numpy (Fortran order,
// big-endian, format versions 2.0/3.0, deflated npz, strings), numpy reading our files, the real
// AMASS sample, and clear errors on damaged or unsupported input.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "io/npy.h"
#include "format/zip.h"
#include "sage/error.h"
#include "test_util.h"

using namespace sage::io;
using sage::test::run_python;
using sage::test::TempDir;

namespace {

using sage::test::error_of;

const std::vector<at::ScalarType> kTypes = {at::kHalf, at::kFloat, at::kDouble, at::kChar, at::kShort,
                                            at::kInt,  at::kLong,  at::kByte,   at::kBool};
const std::vector<std::vector<int64_t>> kShapes = {{}, {0}, {5}, {2, 3}, {2, 0, 3}, {2, 3, 4}};

at::Tensor sample(const std::vector<int64_t>& shape, at::ScalarType type) {
  at::Tensor t =
      torch::arange(at::IntArrayRef(shape).empty() ? 1 : c10::multiply_integers(shape), torch::kDouble);
  t = (t * 7).fmod(23) - 11;  // negative and positive values
  if (type == at::kByte) t = t.abs() * 11;
  if (type == at::kHalf || type == at::kFloat || type == at::kDouble) t = t * 0.25;
  if (type == at::kBool) t = t.gt(0);
  return t.reshape(shape).to(type);
}

TEST(Npy, RoundTripEveryDtypeAndShape) {
  for (auto type : kTypes) {
    for (const auto& shape : kShapes) {
      at::Tensor t = sample(shape, type);
      NpyValue v = parse_npy(serialize_npy(t), "mem.npy");
      ASSERT_FALSE(v.is_string());
      EXPECT_EQ(v.tensor.scalar_type(), type);
      EXPECT_EQ(v.shape, shape);
      EXPECT_EQ(v.tensor.sizes().vec(), shape);
      EXPECT_TRUE(v.tensor.equal(t)) << at::toString(type);
    }
  }
}

TEST(Npy, HeaderIsAlignedAndNonContiguousInputIsWritten) {
  at::Tensor t = torch::arange(12, torch::kFloat).reshape({3, 4}).t();  // non-contiguous
  std::string bytes = serialize_npy(t);
  size_t header_len = uint8_t(bytes[8]) | uint8_t(bytes[9]) << 8;
  EXPECT_EQ((10 + header_len) % 64, 0u);
  EXPECT_EQ(bytes[10 + header_len - 1], '\n');
  EXPECT_TRUE(parse_npy(bytes, "t").tensor.equal(t.contiguous()));
}

TEST(Npy, StringScalarRoundTrip) {
  for (std::string s : {"male", "", "caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x98\x80"}) {
    NpyValue v = parse_npy(serialize_npy_string(s), "s.npy");
    ASSERT_TRUE(v.is_string());
    EXPECT_TRUE(v.shape.empty());
    ASSERT_EQ(v.strings.size(), 1u);
    EXPECT_EQ(v.strings[0], s);
  }
  EXPECT_THROW(serialize_npy_string("bad \xff utf8"), sage::Error);
}

TEST(Npz, RoundTripStoredAndDeflated) {
  TempDir dir;
  for (bool deflate : {false, true}) {
    std::string path = dir.file(deflate ? "d.npz" : "s.npz");
    write_npz(path, {{"a", sample({2, 3}, at::kFloat)}, {"b", sample({}, at::kLong)}}, {{"g", "female"}},
              deflate);
    NpzArchive z = read_npz(path);
    ASSERT_EQ(z.size(), 3u);
    EXPECT_TRUE(z.at("a").tensor.equal(sample({2, 3}, at::kFloat)));
    EXPECT_TRUE(z.at("b").tensor.equal(sample({}, at::kLong)));
    EXPECT_EQ(npz_string(z, "g", path), "female");
    EXPECT_TRUE(npz_has(z, "a"));
    EXPECT_FALSE(npz_has(z, "zz"));
  }
}

TEST(Npz, NumpyReadsWhatWeWrite) {
  SKIP_WITHOUT_PYTHON();
  TempDir dir;
  std::map<std::string, at::Tensor> arrays;
  for (auto type : kTypes) arrays[std::string("t_") + at::toString(type)] = sample({2, 3, 4}, type);
  arrays["empty"] = sample({2, 0, 3}, at::kDouble);
  arrays["scalar"] = sample({}, at::kInt);
  for (bool deflate : {false, true}) {
    std::string path = dir.file(deflate ? "ours_d.npz" : "ours.npz");
    write_npz(path, arrays, {{"gender", "neutral"}}, deflate);
    std::string script =
        "z = np.load(r'" + path +
        "')\n"
        "def sample(shape, dt):\n"
        "    t = np.arange(int(np.prod(shape)), dtype=np.float64)\n"
        "    t = np.fmod(t * 7, 23) - 11\n"
        "    if dt == np.uint8: t = np.abs(t) * 11\n"
        "    if np.dtype(dt).kind == 'f': t = t * 0.25\n"
        "    if dt == np.bool_: t = t > 0\n"
        "    return t.reshape(shape).astype(dt)\n"
        "types = {'Half': np.float16, 'Float': np.float32, 'Double': np.float64, 'Char': np.int8,\n"
        "         'Short': np.int16, 'Int': np.int32, 'Long': np.int64, 'Byte': np.uint8, 'Bool': np.bool_}\n"
        "for name, dt in types.items():\n"
        "    a = z['t_' + name]\n"
        "    assert a.dtype == dt and a.shape == (2, 3, 4), (name, a.dtype, a.shape)\n"
        "    assert np.array_equal(a, sample((2, 3, 4), dt)), name\n"
        "assert z['empty'].shape == (2, 0, 3) and z['empty'].dtype == np.float64\n"
        "assert z['scalar'].shape == () and z['scalar'] == sample((), np.int32)\n"
        "assert z['gender'].dtype == np.dtype('<U7') and str(z['gender']) == 'neutral'\n";
    EXPECT_EQ(run_python(script), 0) << (deflate ? "deflated" : "stored");
  }
  std::string single = dir.file("one.npy");
  write_npy(single, sample({4}, at::kDouble));
  EXPECT_EQ(run_python("a = np.load(r'" + single + "')\nassert a.tolist() == [-2.75, -1.0, 0.75, 2.5], a\n"),
            0);
}

TEST(Npy, ReadsNumpyFortranBigEndianVersionsAndStrings) {
  SKIP_WITHOUT_PYTHON();
  TempDir dir;
  std::string d = dir.path();
  ASSERT_EQ(
      run_python(
          "d = r'" + d +
          "'\n"
          "a = np.arange(24, dtype=np.float64).reshape(2, 3, 4) * 0.5\n"
          "np.save(d + '/fortran.npy', np.asfortranarray(a))\n"
          "np.save(d + '/big_f8.npy', a.astype('>f8'))\n"
          "np.save(d + '/big_i4.npy', (a * 2 - 20).astype('>i4'))\n"
          "np.save(d + '/big_f8_fortran.npy', np.asfortranarray(a.astype('>f8')))\n"
          "np.save(d + '/u2.npy', np.array([0, 1, 65535], dtype='>u2'))\n"
          "np.save(d + '/u4.npy', np.array([0, 4294967295], dtype='<u4'))\n"
          "np.save(d + '/u8.npy', np.array([0, 2**63 - 1], dtype='<u8'))\n"
          "np.save(d + '/u8_big.npy', np.array([2**63], dtype='<u8'))\n"
          "np.save(d + '/bool.npy', np.array([[True, False], [False, True]]))\n"
          "np.save(d + '/str0.npy', np.array('caf\\u00e9'))\n"
          "np.save(d + '/bytes0.npy', np.array(b'abc'))\n"
          "np.save(d + '/str1.npy', np.array(['x', 'yy', '']))\n"
          "np.save(d + '/str_big.npy', np.array(['hi', 'there'], dtype='>U5'))\n"
          "np.save(d + '/str_fortran.npy', np.asfortranarray(np.array([['a', 'b', 'c'], ['d', 'e', 'f']])))\n"
          "np.save(d + '/obj.npy', np.array([{'a': 1}], dtype=object), allow_pickle=True)\n"
          "np.save(d + '/complex.npy', np.array([1j]))\n"
          "with open(d + '/v2.npy', 'wb') as f: np.lib.format.write_array(f, a, version=(2, 0))\n"
          "with open(d + '/v3.npy', 'wb') as f: np.lib.format.write_array(f, a, version=(3, 0))\n"
          "np.savez_compressed(d + '/comp.npz', a=a, s=np.array('male'), e=np.zeros((0, 3)))\n"),
      0);
  at::Tensor a = torch::arange(24, torch::kDouble).reshape({2, 3, 4}) * 0.5;
  for (const char* name : {"fortran.npy", "big_f8.npy", "big_f8_fortran.npy", "v2.npy", "v3.npy"}) {
    NpyValue v = read_npy(dir.file(name));
    EXPECT_EQ(v.tensor.scalar_type(), at::kDouble) << name;
    EXPECT_TRUE(v.tensor.equal(a)) << name;
    EXPECT_TRUE(v.tensor.is_contiguous()) << name;
  }
  EXPECT_EQ(read_npy(dir.file("big_f8.npy")).dtype, ">f8");
  NpyValue i4 = read_npy(dir.file("big_i4.npy"));
  EXPECT_EQ(i4.tensor.scalar_type(), at::kInt);
  EXPECT_TRUE(i4.tensor.equal((a * 2 - 20).to(at::kInt)));

  NpyValue u2 = read_npy(dir.file("u2.npy"));
  EXPECT_EQ(u2.tensor.scalar_type(), at::kInt);
  EXPECT_EQ(u2.tensor[2].item<int>(), 65535);
  NpyValue u4 = read_npy(dir.file("u4.npy"));
  EXPECT_EQ(u4.tensor.scalar_type(), at::kLong);
  EXPECT_EQ(u4.tensor[1].item<int64_t>(), 4294967295LL);
  EXPECT_EQ(read_npy(dir.file("u8.npy")).tensor[1].item<int64_t>(), std::numeric_limits<int64_t>::max());
  EXPECT_CONTAINS(error_of([&] { read_npy(dir.file("u8_big.npy")); }), "uint64");

  NpyValue b = read_npy(dir.file("bool.npy"));
  EXPECT_EQ(b.tensor.scalar_type(), at::kBool);
  EXPECT_TRUE(b.tensor.equal(torch::eye(2).to(at::kBool)));

  NpyValue s0 = read_npy(dir.file("str0.npy"));
  ASSERT_TRUE(s0.is_string());
  EXPECT_TRUE(s0.shape.empty());
  EXPECT_EQ(s0.strings, std::vector<std::string>{"caf\xc3\xa9"});
  EXPECT_EQ(read_npy(dir.file("bytes0.npy")).strings, std::vector<std::string>{"abc"});
  NpyValue s1 = read_npy(dir.file("str1.npy"));
  EXPECT_EQ(s1.shape, std::vector<int64_t>{3});
  EXPECT_EQ(s1.strings, (std::vector<std::string>{"x", "yy", ""}));
  EXPECT_EQ(read_npy(dir.file("str_big.npy")).strings, (std::vector<std::string>{"hi", "there"}));
  EXPECT_EQ(read_npy(dir.file("str_fortran.npy")).strings,
            (std::vector<std::string>{"a", "b", "c", "d", "e", "f"}));

  EXPECT_CONTAINS(error_of([&] { read_npy(dir.file("obj.npy")); }),
                  "object arrays (pickled) are not supported");
  EXPECT_CONTAINS(error_of([&] { read_npy(dir.file("obj.npy")); }), dir.file("obj.npy"));
  EXPECT_CONTAINS(error_of([&] { read_npy(dir.file("complex.npy")); }), "unsupported dtype '<c16'");

  NpzArchive z = read_npz(dir.file("comp.npz"));
  EXPECT_TRUE(z.at("a").tensor.equal(a));
  EXPECT_EQ(npz_string(z, "s", "comp"), "male");
  EXPECT_EQ(z.at("e").shape, (std::vector<int64_t>{0, 3}));
}

// NaN or Inf in an output means a failed computation: the writers refuse it, as the BVH writer
// does, and leave no file.
TEST(Npy, WritersRefuseNonFiniteValues) {
  TempDir dir;
  at::Tensor poses = torch::zeros({3, 2});
  poses[1][1] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(error_of([&] { write_npy(dir.file("p.npy"), poses); }),
            dir.file("p.npy") + ": array of shape [3, 2]: holds NaN or infinite values; nothing written");
  EXPECT_EQ(
      error_of([&] {
        write_npz(dir.file("m.npz"),
                  {{"fps", torch::tensor(60.0)}, {"trans", torch::full({2, 3}, INFINITY, torch::kDouble)}});
      }),
      dir.file("m.npz") + "[trans]: array of shape [2, 3]: holds NaN or infinite values; nothing written");
  EXPECT_FALSE(std::filesystem::exists(dir.file("p.npy")));
  EXPECT_FALSE(std::filesystem::exists(dir.file("m.npz")));
  write_npz(dir.file("ok.npz"), {{"count", torch::tensor({1, 2}, torch::kLong)}, {"x", torch::ones({2})}});
  EXPECT_EQ(read_npz(dir.file("ok.npz")).size(), 2u);
}

TEST(Npy, ClearErrors) {
  std::string good = serialize_npy(torch::arange(6, torch::kFloat).reshape({2, 3}));
  EXPECT_CONTAINS(error_of([&] { parse_npy("PK\x03\x04 not npy at all", "f.npy"); }), "f.npy: bad magic");
  std::string bad_dict = good;
  bad_dict.replace(bad_dict.find("'shape'"), 7, "'shap' ");
  EXPECT_CONTAINS(error_of([&] { parse_npy(bad_dict, "f.npy"); }), "bad npy header dict");
  std::string garbled = good;
  garbled[12] = '@';
  EXPECT_CONTAINS(error_of([&] { parse_npy(garbled, "f.npy"); }), "bad npy header dict");
  EXPECT_CONTAINS(error_of([&] { parse_npy(good.substr(0, good.size() - 4), "f.npy"); }),
                  "data size mismatch: shape (2, 3) of <f4 needs 24 bytes, the file has 20");
  std::string huge = good;
  huge.replace(huge.find("(2, 3)"), 6, "(9999999999999, 99999999999)");
  EXPECT_CONTAINS(error_of([&] { parse_npy(huge, "f.npy"); }), "data size mismatch");
  std::string version = good;
  version[6] = 9;
  EXPECT_CONTAINS(error_of([&] { parse_npy(version, "f.npy"); }), "unsupported npy format version 9.0");
  EXPECT_THROW(serialize_npy(torch::zeros({2}, torch::kComplexFloat)), sage::Error);

  // Inside an npz the message names file[key].
  sage::format::ZipWriter w;
  w.add("poses.npy", good.substr(0, good.size() - 1));
  TempDir dir;
  w.write(dir.file("x.npz"));
  EXPECT_CONTAINS(error_of([&] { read_npz(dir.file("x.npz")); }),
                  dir.file("x.npz") + "[poses]: data size mismatch");
  NpzArchive z;
  z["a"].tensor = torch::zeros({3, 2}, torch::kDouble);
  z["a"].shape = {3, 2};
  z["a"].dtype = "<f8";
  EXPECT_CONTAINS(error_of([&] { npz_get(z, "b", "m.npz"); }), "m.npz[b]: missing key (the file has: a)");
  EXPECT_CONTAINS(error_of([&] {
                    npz_float_array(z, "a", "m.npz", {-1, 3});
                  }),
                  "m.npz[a]: expected a numeric array of shape (*, 3), got float64 array of shape (3, 2)");
  EXPECT_EQ(npz_float_array(z, "a", "m.npz", {3, -1}).sizes().vec(), (std::vector<int64_t>{3, 2}));
  EXPECT_CONTAINS(error_of([&] { npz_string(z, "a", "m.npz"); }), "m.npz[a]: expected a string scalar");
  EXPECT_CONTAINS(error_of([&] { read_npy(dir.path()); }), "is a directory");
}

TEST(Npy, CorruptInputsOnlyThrowSageError) {
  std::map<std::string, at::Tensor> arrays = {{"f", sample({3, 4}, at::kDouble)},
                                              {"b", sample({5}, at::kBool)}};
  const std::string npy = serialize_npy(sample({3, 4}, at::kFloat));
  const std::string str = serialize_npy_string("hello");
  TempDir dir;
  write_npz(dir.file("s.npz"), arrays, {{"g", "male"}}, false);
  write_npz(dir.file("d.npz"), arrays, {{"g", "male"}}, true);
  const std::vector<std::string> inputs = {npy, str, sage::test::read_bytes(dir.file("s.npz")),
                                           sage::test::read_bytes(dir.file("d.npz"))};
  std::mt19937 rng(42);
  int errors = 0, trials = 0;
  for (size_t which = 0; which < inputs.size(); ++which) {
    for (int trial = 0; trial < 250; ++trial, ++trials) {
      std::string bytes = inputs[which];
      if (trial % 3 == 0) {
        bytes.resize(rng() % bytes.size());
      } else {
        // Flips concentrated on the first 160 bytes (magic, header dict) half the time.
        for (int k = 0, n = 1 + rng() % 3; k < n; ++k) {
          size_t at = trial % 2 ? rng() % std::min<size_t>(bytes.size(), 160) : rng() % bytes.size();
          bytes[at] ^= char(1 + rng() % 255);
        }
      }
      try {
        if (which < 2) {
          parse_npy(bytes, "fuzz.npy");
        } else {
          sage::test::write_bytes(dir.file("fuzz.npz"), bytes);
          read_npz(dir.file("fuzz.npz"));
        }
      } catch (const sage::Error&) {
        ++errors;
      }
    }
  }
  EXPECT_GT(errors, trials / 3);
}

// The real AMASS file: every array with values recorded from numpy (float.hex) when this test
// was written.
TEST(Npz, AmassSampleReadsExactly) {
  std::string path = std::string(SAGE_SHARED_DIR) + "/reference/amass_sample.npz";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " not present";
  NpzArchive z = read_npz(path);
  std::vector<std::string> keys;
  for (const auto& [k, v] : z) keys.push_back(k);
  EXPECT_EQ(keys, (std::vector<std::string>{"betas", "dmpls", "gender", "marker_data", "marker_labels",
                                            "mocap_framerate", "poses", "trans"}));
  auto check = [&](const std::string& key, std::vector<int64_t> shape, double sum,
                   std::vector<std::pair<int64_t, double>> elements) {
    const NpyValue& v = z.at(key);
    EXPECT_EQ(v.dtype, "<f8") << key;
    EXPECT_EQ(v.shape, shape) << key;
    ASSERT_EQ(v.tensor.scalar_type(), at::kDouble) << key;
    at::Tensor flat = v.tensor.reshape(-1);
    double total = flat.nansum().item<double>();
    EXPECT_NEAR(total, sum, 1e-9 * std::max(1.0, std::abs(sum))) << key;  // summation order differs
    for (auto [i, value] : elements) EXPECT_EQ(flat[i].item<double>(), value) << key << "[" << i << "]";
  };
  check("poses", {601, 156}, 0x1.7654111ef870cp+11,
        {{0, 0x1.c6478c892919cp-1},
         {1, 0x1.d334d975aeb03p-1},
         {46878, -0x1.4b4d836199545p-3},
         {93755, 0x1.8b76f7f380a2cp-2}});
  check("trans", {601, 3}, 0x1.739f4b837fe94p+8,
        {{0, -0x1.972ccdec74a5bp-3},
         {1, 0x1.17c275c03a701p-3},
         {901, 0x1.1c7e9c33c97b8p-3},
         {1802, 0x1.5b952bd96ee0ap-1}});
  check("betas", {16}, 0x1.2bce8938bcb12p+3,
        {{0, 0x1.1b64ad375f31cp+1},
         {1, 0x1.00caee8c7ce3fp+1},
         {8, 0x1.12a952e90fc21p-4},
         {15, 0x1.9d140a9a2be1cp-3}});
  check("dmpls", {601, 8}, -0x1.bb7c93876bdbep+9,
        {{0, 0x1.0015fe419b1f5p-1},
         {1, -0x1.2cf46c4551d1cp-1},
         {2404, 0x1.b36213b8e4e47p-1},
         {4807, 0x1.9a01f86a5e318p-1}});
  check("mocap_framerate", {}, 120.0, {{0, 120.0}});
  check("marker_data", {601, 85, 3}, 0x1.395f6bbaf5ef2p+15,
        {{0, -0x1.23eb083126e98p-4},
         {1, -0x1.278049ba5e354p-6},
         {76627, -0x1.c9c0df3b645a2p-3},
         {153254, 0x1.b5a38d4fdf3b6p-1}});
  EXPECT_EQ(z.at("marker_data").tensor.isnan().sum().item<int64_t>(), 3);

  EXPECT_EQ(z.at("gender").dtype, "<U4");
  EXPECT_EQ(npz_string(z, "gender", path), "male");
  const NpyValue& labels = z.at("marker_labels");
  EXPECT_EQ(labels.dtype, "|S7");
  ASSERT_EQ(labels.strings.size(), 85u);
  EXPECT_EQ(labels.strings[0], "LFHD");
  EXPECT_EQ(labels.strings[4], "LFSH");
  EXPECT_EQ(labels.strings[10], "LELB");
  EXPECT_EQ(labels.strings[84], "LTTIP");
}

}  // namespace
