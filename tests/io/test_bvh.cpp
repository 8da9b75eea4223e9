// BVH: write/read round trip, hand-written files with mixed channels and End Sites, gzip,
// precise errors for malformed files, randomized corruption, and the real files when present.
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <zlib.h>

#include <cmath>
#include <filesystem>
#include <random>

#include "core/limits.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "io/bvh.h"
#include "sage/error.h"
#include "tensor_test_util.h"
#include "test_util.h"

using namespace sage;

namespace {

using sage::test::elementary;
using sage::test::kF64;

// Four joints: a 6-channel root (ZYX), a 3-channel XYZ chest, a one-channel head with its brace
// on the name line, and a 6-channel leg whose position channels come first in XZY order.
const char* kMixedBvh =
    "HIERARCHY\n"
    "ROOT Hips\n"
    "{\n"
    "\tOFFSET 1 2 3\n"
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
    "\tJOINT Chest\n"
    "\t{\n"
    "\t\tOFFSET 0 10 0\n"
    "\t\tCHANNELS 3 Xrotation Yrotation Zrotation\n"
    "\t\tJOINT Head {\n"
    "\t\t\tOFFSET 0 5 0\n"
    "\t\t\tCHANNELS 1 Yrotation\n"
    "\t\t\tEnd Site\n"
    "\t\t\t{\n"
    "\t\t\t\tOFFSET 0 2 0\n"
    "\t\t\t}\n"
    "\t\t}\n"
    "\t}\n"
    "\tJOINT Left Leg\n"
    "\t{\n"
    "\t\tOFFSET 3 0 0\n"
    "\t\tCHANNELS 6 Xposition Yposition Zposition Xrotation Zrotation Yrotation\n"
    "\t\tEnd Site { OFFSET 0 -4 0 }\n"
    "\t}\n"
    "}\n"
    "MOTION\n"
    "Frames: 2\n"
    "Frame Time: .5\n"
    "10 20 30 0 0 0  0 0 0  0  3 0 0 0 0 0\n"
    "0 0 0 90 0 0  90 0 0  0  0 0 7 90 90 0\n";  // line 30

std::string replace_once(std::string text, const std::string& from, const std::string& to) {
  auto pos = text.find(from);
  EXPECT_NE(pos, std::string::npos) << from;
  return text.replace(pos, from.size(), to);
}

// The message of the sage::Error that parsing `text` throws ("" if it parses).
std::string parse_error(const std::string& text) {
  try {
    io::parse_bvh(text, "test.bvh");
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

geo::Skeleton test_skeleton() {
  // An SMPL-shaped tree (parents not in depth-first order) with random bone offsets in metres.
  torch::manual_seed(5);
  auto joints = torch::randn({22, 3}, kF64) * 0.3;
  return geo::smpl::skeleton_from_rest_joints(joints);
}

}  // namespace

TEST(Bvh, WriteReadReproducesJointPositions) {
  test::TempDir dir;
  auto skeleton = test_skeleton();
  const int64_t T = 12;
  auto aa = torch::randn({T, 22, 3}, kF64);
  auto R = geo::axis_angle_to_matrix(aa);
  auto trans = torch::randn({T, 3}, kF64);
  auto fk = geo::forward_kinematics(skeleton, R, trans);
  for (const std::string order : {"ZXY", "XYZ", "ZYX", "YZX"}) {
    const auto path = dir.file("motion_" + order + ".bvh");
    io::write_bvh(path, skeleton, R, fk.positions.select(1, 0), 60.0, order);
    auto motion = io::read_bvh(path);
    ASSERT_EQ(motion.joints.size(), 22u);
    EXPECT_EQ(motion.num_frames(), T);
    EXPECT_NEAR(motion.fps(), 60.0, 1e-6);
    EXPECT_EQ(motion.num_channels(), 6 + 21 * 3);
    EXPECT_EQ(motion.joints[0].channels[3], std::string(1, order[0]) + "rotation");
    auto positions = motion.joint_positions();
    auto rotations = motion.local_rotations();
    // The file lists joints depth-first; match them by name.
    for (int j = 0; j < 22; ++j) {
      const int k = motion.skeleton().index_of(skeleton.names[j]);
      ASSERT_GE(k, 0) << skeleton.names[j];
      EXPECT_LT(sage::test::max_abs_diff(positions.select(1, k), fk.positions.select(1, j)), 1e-5)
          << order << " " << j;
      EXPECT_LT(sage::test::max_abs_diff(rotations.select(1, k), R.select(1, j)), 1e-7) << order << " " << j;
    }
    // Leaves got End Sites.
    EXPECT_TRUE(motion.joints[motion.skeleton().index_of("head")].has_end_site);
  }
  EXPECT_THROW(io::write_bvh(dir.file("bad.bvh"), skeleton, R, trans, 60.0, "XXY"), Error);
  EXPECT_THROW(io::write_bvh(dir.file("bad.bvh"), skeleton, R.narrow(1, 0, 21), trans, 60.0), Error);
  EXPECT_THROW(io::write_bvh(dir.file("bad.bvh"), skeleton, R, trans, 0.0), Error);
  EXPECT_FALSE(std::filesystem::exists(dir.file("bad.bvh")));
}

TEST(Bvh, ParsesMixedChannelCountsAndOrders) {
  auto motion = io::parse_bvh(kMixedBvh, "mixed.bvh");
  ASSERT_EQ(motion.joints.size(), 4u);
  EXPECT_EQ(motion.joints[3].name, "Left Leg");
  EXPECT_EQ(motion.joints[2].name, "Head");
  EXPECT_EQ(motion.joints[2].parent, 1);
  EXPECT_EQ(motion.joints[3].parent, 0);
  EXPECT_TRUE(motion.joints[2].has_end_site);
  EXPECT_EQ(motion.joints[2].end_site[1], 2.0);
  EXPECT_EQ(motion.joints[3].end_site[1], -4.0);
  EXPECT_FALSE(motion.joints[1].has_end_site);
  EXPECT_EQ(motion.num_channels(), 16);
  EXPECT_EQ(motion.num_frames(), 2);
  EXPECT_DOUBLE_EQ(motion.fps(), 2.0);
  EXPECT_EQ(motion.joints[1].channels, (std::vector<std::string>{"Xrotation", "Yrotation", "Zrotation"}));

  auto positions = motion.joint_positions();
  // Frame 0: no rotation; the leg's position channels (3,0,0) replace its offset.
  auto expected0 =
      torch::tensor({10.0, 20.0, 30.0, 10.0, 30.0, 30.0, 10.0, 35.0, 30.0, 13.0, 20.0, 30.0}, kF64);
  EXPECT_LT(sage::test::max_abs_diff(positions[0].reshape(-1), expected0), 1e-12);
  // Frame 1: root Z 90 maps the chest offset (0,10,0) to (-10,0,0); the chest's X 90 then
  // Z 90 carry the head offset (0,5,0) to (0,0,5); the leg's position (0,0,7) stays on Z.
  auto expected1 = torch::tensor({0.0, 0.0, 0.0, -10.0, 0.0, 0.0, -10.0, 0.0, 5.0, 0.0, 0.0, 7.0}, kF64);
  EXPECT_LT(sage::test::max_abs_diff(positions[1].reshape(-1), expected1), 1e-12);
  // The leg's rotation is R_X(90) R_Z(90) R_Y(0), in its channel order.
  auto local = motion.local_rotations();
  EXPECT_LT(sage::test::max_abs_diff(local[1][3], torch::matmul(elementary('X', 90), elementary('Z', 90))),
            1e-12);
  EXPECT_LT(sage::test::max_abs_diff(local[1][0], elementary('Z', 90)), 1e-12);
  auto translations = motion.local_translations();
  EXPECT_LT(sage::test::max_abs_diff(translations[1][1], torch::tensor({0.0, 10.0, 0.0}, kF64)), 0.0 + 1e-15);
  auto skeleton = motion.skeleton();
  skeleton.validate("mixed");
  EXPECT_LT(sage::test::max_abs_diff(skeleton.offsets[3], torch::tensor({3.0, 0.0, 0.0}, kF64)), 0.0 + 1e-15);

  // Windows line endings and the "Frames :" spelling parse the same.
  std::string crlf;
  for (char c : std::string(kMixedBvh)) crlf += c == '\n' ? std::string("\r\n") : std::string(1, c);
  crlf = replace_once(crlf, "Frames:", "Frames :");
  EXPECT_TRUE(torch::equal(io::parse_bvh(crlf, "crlf.bvh").channels, motion.channels));
}

TEST(Bvh, ReadsGzip) {
  test::TempDir dir;
  const auto path = dir.file("mixed.bvh.gz");
  gzFile gz = gzopen(path.c_str(), "wb");
  ASSERT_NE(gz, nullptr);
  const std::string text = kMixedBvh;
  ASSERT_EQ(gzwrite(gz, text.data(), static_cast<unsigned>(text.size())), int(text.size()));
  gzclose(gz);
  auto motion = io::read_bvh(path);
  EXPECT_TRUE(torch::equal(motion.channels, io::parse_bvh(text, "x").channels));
  // A truncated gzip stream is an error, not a crash.
  auto bytes = test::read_bytes(path);
  test::write_bytes(dir.file("cut.bvh.gz"), bytes.substr(0, bytes.size() / 2));
  EXPECT_THROW(io::read_bvh(dir.file("cut.bvh.gz")), Error);
  EXPECT_THROW(io::read_bvh(dir.file("missing.bvh")), Error);
}

// Bombs: a small .bvh.gz inflating past the limit, a header declaring more values than any
// motion holds. Both fail at once with the limit named (nothing is allocated for them).
TEST(Bvh, BombsStopAtTheLimits) {
  test::TempDir dir;
  const auto path = dir.file("bomb.bvh.gz");
  gzFile gz = gzopen(path.c_str(), "wb1");
  ASSERT_NE(gz, nullptr);
  const std::string head = std::string(kMixedBvh).substr(0, std::string(kMixedBvh).find("Frames:"));
  gzwrite(gz, head.data(), unsigned(head.size()));
  const std::string zeros(1 << 20, '0');
  for (uint64_t written = 0; written <= kMaxInflatedBytes; written += zeros.size())
    ASSERT_EQ(gzwrite(gz, zeros.data(), unsigned(zeros.size())), int(zeros.size()));
  gzclose(gz);
  EXPECT_LT(std::filesystem::file_size(path), 2u << 20);
  std::string message;
  try {
    io::read_bvh(path);
  } catch (const Error& e) {
    message = e.what();
  }
  EXPECT_EQ(message, path +
                         ": gzip data inflates to more than 128 MiB (the most any input of this "
                         "project holds)");
  // A trailer that understates the size (ISIZE, refused up front when honest) changes nothing:
  // inflation still stops at the limit.
  std::string bytes = test::read_bytes(path);
  std::fill(bytes.end() - 4, bytes.end(), '\0');
  const auto lying = dir.file("lying.bvh.gz");
  test::write_bytes(lying, bytes);
  message.clear();
  try {
    io::read_bvh(lying);
  } catch (const Error& e) {
    message = e.what();
  }
  EXPECT_EQ(message, lying +
                         ": gzip data inflates to more than 128 MiB (the most any input of this "
                         "project holds)");

  const std::string many = replace_once(kMixedBvh, "Frames: 2", "Frames: 2000000000");
  EXPECT_EQ(parse_error(many),
            "test.bvh:27: Frames: 2000000000 x 16 channels is more than the 16777216 "
            "values any motion of this project holds");
}

// A chain of `depth` joints, one frame.
std::string chain_bvh(int depth) {
  std::string text = "HIERARCHY\nROOT j0\n";
  for (int i = 0; i < depth; ++i)
    text += (i ? "JOINT j" + std::to_string(i) + "\n" : "") + "{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n";
  text += "End Site\n{\nOFFSET 0 1 0\n}\n";
  for (int i = 0; i < depth; ++i) text += "}\n";
  text += "MOTION\nFrames: 1\nFrame Time: 0.0166667\n";
  for (int i = 0; i < depth; ++i) text += "0 ";
  return text + "\n";
}

// A chain 100,000 deep took a minute to render: the reader stops at 256 joints deep, the line
// of the first joint beyond named.
TEST(Bvh, DeepChainsAreRefused) {
  EXPECT_EQ(io::parse_bvh(chain_bvh(256), "test.bvh").joints.size(), 256u);
  EXPECT_EQ(parse_error(chain_bvh(100000)),
            "test.bvh:1026: joint 'j256' lies deeper than 256 joints below the root (a human skeleton is "
            "some 20 deep)");
}

TEST(Bvh, MalformedFilesNameTheLineAndTheProblem) {
  const std::string good = kMixedBvh;
  struct Case {
    std::string text, needle;
  };
  std::vector<Case> cases = {
      {good.substr(0, good.size() - 20), "test.bvh:30: expected 16 values"},
      {good.substr(0, good.rfind("0 0 0 90")), "declares 2 frames but the file has 1"},
      {replace_once(good, "Frames: 2", "Frames: 3"), "declares 3 frames but the file has 2"},
      {replace_once(good, "Frames: 2", "Frames: 1"), "test.bvh:30: more frame lines"},
      {replace_once(good, "10 20 30", "10 2x0 30"), "test.bvh:29: expected a finite number, found '2x0'"},
      {replace_once(good, "10 20 30", "10 nan 30"), "test.bvh:29: expected a finite number, found 'nan'"},
      {replace_once(good, "10 20 30", "10 1e999 30"), "test.bvh:29: expected a finite number"},
      {replace_once(good, "10 20 30 0", "10 20 30"),
       "test.bvh:29: expected 16 values (one per channel), found 15"},
      {replace_once(good, "CHANNELS 1 Yrotation", "CHANNELS 1 Wrotation"),
       "test.bvh:12: expected a channel name"},
      {replace_once(good, "CHANNELS 3 Xrotation", "CHANNELS -3 Xrotation"),
       "test.bvh:9: expected a channel count"},
      {replace_once(good, "OFFSET 0 10 0", "OFFSET 0 1.0.0 0"), "test.bvh:8: expected an OFFSET value"},
      {good.substr(0, good.find("MOTION")), "expected MOTION after the hierarchy, found end of file"},
      {replace_once(good, "MOTION", "MOTON"), "test.bvh:26: expected MOTION"},
      {replace_once(good, "Frame Time: .5", "Frame Time: 0"), "test.bvh:28: frame time must be 0.001 to 1 s"},
      {replace_once(good, "Frame Time: .5", "Frame Time: 1e300"),
       "test.bvh:28: frame time must be 0.001 to 1 s (1000 to 1 fps), found 1e+300"},
      {replace_once(good, "HIERARCHY", "HIERARCH"), "test.bvh:1: expected 'HIERARCHY'"},
      {replace_once(good, "\tOFFSET 1 2 3\n", ""), "joint 'Hips' has no OFFSET"},
      {good.substr(0, good.find("JOINT Left Leg")), "found end of file"},
      {replace_once(good, "End Site\n", "End Sight\n"), "test.bvh:13: expected 'Site'"},
      {"", "test.bvh:1: expected 'HIERARCHY', found end of file"},
  };
  for (const auto& c : cases) {
    const auto message = parse_error(c.text);
    EXPECT_NE(message.find(c.needle), std::string::npos)
        << "expected '" << c.needle << "' in '" << message << "'";
    EXPECT_EQ(message.find('\n'), std::string::npos) << message;
  }
}

TEST(Bvh, RandomCorruptionNeverCrashes) {
  test::TempDir dir;
  auto skeleton = test_skeleton();
  auto R = geo::axis_angle_to_matrix(torch::randn({3, 22, 3}, kF64));
  io::write_bvh(dir.file("w.bvh"), skeleton, R, torch::randn({3, 3}, kF64), 30.0);
  const std::vector<std::string> bases = {kMixedBvh, test::read_bytes(dir.file("w.bvh"))};
  std::mt19937 rng(1234);
  int parsed = 0, rejected = 0;
  for (int variant = 0; variant < 600; ++variant) {
    std::string text = bases[variant % 2];
    auto pick = [&](size_t n) { return std::uniform_int_distribution<size_t>(0, n - 1)(rng); };
    switch (variant % 5) {
      case 0:  // truncate
        text.resize(pick(text.size()));
        break;
      case 1:  // flip random bytes (any value, including NUL and newlines)
        for (int k = 0, n = 1 + int(pick(4)); k < n; ++k) text[pick(text.size())] = char(pick(256));
        break;
      case 2: {  // delete a random token
        size_t start = pick(text.size());
        while (start > 0 && !std::isspace(static_cast<unsigned char>(text[start - 1]))) --start;
        size_t end = start;
        while (end < text.size() && !std::isspace(static_cast<unsigned char>(text[end]))) ++end;
        text.erase(start, end - start);
        break;
      }
      case 3: {  // insert a plausible but misplaced token
        const std::vector<std::string> tokens = {" { ",      " } ",    " JOINT x\n",         " End Site ",
                                                 " OFFSET ", " nan ",  " CHANNELS 9999999 ", " MOTION ",
                                                 "\n",       " -0.5 ", " Frames: 1 "};
        text.insert(pick(text.size()), tokens[pick(tokens.size())]);
        break;
      }
      default:  // swap two random lines' contents by cutting a line
        text.erase(pick(text.size()), pick(60));
        break;
    }
    try {
      auto motion = io::parse_bvh(text, "fuzz.bvh");
      auto positions = motion.joint_positions();  // derived data must work on whatever parsed
      EXPECT_EQ(positions.size(0), motion.num_frames());
      ++parsed;
    } catch (const Error& e) {
      EXPECT_EQ(std::string(e.what()).rfind("fuzz.bvh:", 0), 0u) << e.what();
      ++rejected;
    } catch (const std::exception& e) {
      ADD_FAILURE() << "variant " << variant << " threw a non-sage exception: " << e.what();
    }
  }
  EXPECT_GT(rejected, 300);
  EXPECT_GT(parsed, 0);
}

TEST(Bvh, RealCmuFile) {
  const std::string path = std::string(SAGE_SHARED_DIR) + "/data/cmu/131_01.bvh.gz";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " not present";
  auto motion = io::read_bvh(path);
  EXPECT_EQ(motion.joints.size(), 31u);
  EXPECT_EQ(motion.num_frames(), 994);
  EXPECT_NEAR(motion.fps(), 120.0, 0.01);
  EXPECT_EQ(motion.joints[0].name, "Hips");
  auto positions = motion.joint_positions();
  EXPECT_TRUE(torch::isfinite(positions).all().item<bool>());
  // The root's world position is its position channels.
  EXPECT_LT(sage::test::max_abs_diff(positions.select(1, 0), motion.channels.narrow(1, 0, 3)), 1e-12);
}

TEST(Bvh, RealBandaiNamcoFile) {
  const std::string path =
      std::string(SAGE_SHARED_DIR) + "/data/bandai-namco-2/dataset-2_raise-up-both-hands_active_001.bvh.gz";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " not present";
  auto motion = io::read_bvh(path);
  EXPECT_EQ(motion.joints.size(), 22u);
  EXPECT_EQ(motion.num_channels(), 22 * 6);
  EXPECT_NEAR(motion.fps(), 30.0, 0.01);
  EXPECT_GT(motion.num_frames(), 0);
  EXPECT_EQ(motion.joints[1].name, "Hips");
  EXPECT_TRUE(torch::isfinite(motion.joint_positions()).all().item<bool>());
}
