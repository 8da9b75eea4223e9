#include <gtest/gtest.h>

#include <cmath>
#include <sstream>

#include "geometry/rotation.h"
#include "io/recording.h"
#include "sage/error.h"
#include "test_util.h"

namespace sage::io {
namespace {

using sage::test::TempDir;

const char* kHeader =
    "timestamp,head_px,head_py,head_pz,head_qx,head_qy,head_qz,head_qw,"
    "left_px,left_py,left_pz,left_qx,left_qy,left_qz,left_qw,"
    "right_px,right_py,right_pz,right_qx,right_qy,right_qz,right_qw\n";

// One CSV row: every tracker at `position` + its index along x, with quaternion (x,y,z,w).
std::string row(double t, std::array<double, 3> p, std::array<double, 4> q = {0, 0, 0, 1}) {
  std::ostringstream s;
  s.precision(17);
  s << t;
  for (int k = 0; k < 3; ++k)
    s << "," << p[0] + k << "," << p[1] << "," << p[2] << "," << q[0] << "," << q[1] << "," << q[2] << ","
      << q[3];
  return s.str() + "\n";
}

std::string uniform_rows(int n, double fps) {
  std::string out;
  for (int i = 0; i < n; ++i) out += row(i / fps, {0.01 * i, 1.5, 0.2});
  return out;
}

std::string error_of(const std::string& path, const RecordingOptions& options = {}) {
  try {
    read_recording(path, options);
  } catch (const sage::Error& e) {
    return e.what();
  }
  return "(no error)";
}

bool contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

bool has_warning(const TrackerRecording& rec, const std::string& part) {
  for (const auto& w : rec.warnings)
    if (contains(w, part)) return true;
  return false;
}

at::Tensor columns(std::array<double, 3> c0, std::array<double, 3> c1, std::array<double, 3> c2) {
  auto R = at::empty({3, 3}, at::kDouble);
  for (int i = 0; i < 3; ++i) R[i][0] = c0[i], R[i][1] = c1[i], R[i][2] = c2[i];
  return R;
}

TEST(Recording, ParsesCsvAt60Fps) {
  TempDir dir;
  auto path = dir.file("rec.csv");
  sage::test::write_bytes(path, std::string("# comment\n") + kHeader + uniform_rows(30, 60));
  auto rec = read_recording(path);
  ASSERT_EQ(rec.num_frames(), 30);
  EXPECT_FALSE(rec.resampled);
  EXPECT_TRUE(rec.warnings.empty());
  EXPECT_DOUBLE_EQ(rec.fps, 60);
  EXPECT_NEAR(rec.source_fps, 60, 1e-6);
  EXPECT_TRUE(at::allclose(rec.rotations, at::eye(3, at::kDouble).expand({30, 3, 3, 3})));
  EXPECT_NEAR(rec.positions[7][0][0].item<double>(), 0.07, 1e-12);
  EXPECT_NEAR(rec.positions[7][2][0].item<double>(), 2.07, 1e-12);  // right = index 2
  EXPECT_NEAR(rec.positions[7][1][1].item<double>(), 1.5, 1e-12);
}

TEST(Recording, CsvColumnsMayComeInAnyOrder) {
  TempDir dir;
  auto path = dir.file("rec.csv");
  // swap head_px and timestamp columns
  std::string header = kHeader;
  header.replace(0, std::string("timestamp,head_px").size(), "head_px,timestamp");
  std::string body;
  for (int i = 0; i < 3; ++i) {
    std::string r = row(i / 60.0, {0.5, 0, 0});
    auto c1 = r.find(',');
    auto c2 = r.find(',', c1 + 1);
    body += r.substr(c1 + 1, c2 - c1 - 1) + "," + r.substr(0, c1) + r.substr(c2);
  }
  sage::test::write_bytes(path, header + body);
  auto rec = read_recording(path);
  ASSERT_EQ(rec.num_frames(), 3);
  EXPECT_NEAR(rec.positions[2][0][0].item<double>(), 0.5, 1e-12);
}

TEST(Recording, ParsesJsonWithItsFrame) {
  TempDir dir;
  auto path = dir.file("rec.json");
  std::string frames;
  for (int i = 0; i < 4; ++i) {
    std::string pose =
        "{\"position\": [0, 1.6, " + std::to_string(-0.1 * i) + "], \"orientation\": [0, 0, 0, 1]}";
    frames += std::string(i ? "," : "") + "{\"t\": " + std::to_string(i / 60.0) + ", \"head\": " + pose +
              ", \"left\": " + pose + ", \"right\": " + pose + "}";
  }
  sage::test::write_bytes(path, "{\"frame\": \"openxr\", \"frames\": [" + frames + "]}");
  auto rec = read_recording(path);
  EXPECT_EQ(rec.frame, engine::World::OpenXR);
  ASSERT_EQ(rec.num_frames(), 4);
  // OpenXR (x, y, z) -> AMASS (x, -z, y): y-up 1.6 becomes z, -z forward becomes +y
  EXPECT_NEAR(rec.positions[3][0][2].item<double>(), 1.6, 1e-12);
  EXPECT_NEAR(rec.positions[3][0][1].item<double>(), 0.3, 1e-6);

  RecordingOptions unity;
  unity.frame = engine::World::Unity;
  EXPECT_TRUE(contains(error_of(path, unity), "the file says frame 'openxr' but 'unity'"));
}

TEST(Recording, JsonErrorsNameTheFrameAndField) {
  TempDir dir;
  auto path = dir.file("bad.json");
  sage::test::write_bytes(path,
                          "{\"frames\": [{\"t\": 0, \"head\": {\"position\": [0, 0], "
                          "\"orientation\": [0, 0, 0, 1]}}]}");
  EXPECT_TRUE(contains(error_of(path), "bad.json[frames.0]: head.position: expected an array of 3"))
      << error_of(path);
  sage::test::write_bytes(path, "{\"frames\": [");
  EXPECT_TRUE(contains(error_of(path), "bad.json: invalid JSON")) << error_of(path);
  sage::test::write_bytes(path, "{\"frames\": [{\"t\": null}]}");
  EXPECT_TRUE(contains(error_of(path), "bad.json[frames.0]: t is null")) << error_of(path);
}

TEST(Recording, CsvErrorsNameTheLine) {
  TempDir dir;
  auto path = dir.file("bad.csv");
  std::string no_left_qw = kHeader;
  no_left_qw.replace(no_left_qw.find("left_qw"), 7, "left_qq");
  sage::test::write_bytes(path, no_left_qw + uniform_rows(3, 60));
  EXPECT_TRUE(contains(error_of(path), "bad.csv:1: missing column 'left_qw'")) << error_of(path);

  std::string rows = uniform_rows(3, 60);
  std::string broken = rows;
  broken.replace(broken.find("1.5", broken.find('\n')), 3, "abc");  // second data row
  sage::test::write_bytes(path, kHeader + broken);
  EXPECT_TRUE(contains(error_of(path), "bad.csv:3: column 'head_py': 'abc' is not a number"))
      << error_of(path);

  broken = rows;
  broken.replace(broken.find("1.5"), 3, "nan");
  sage::test::write_bytes(path, kHeader + broken);
  EXPECT_TRUE(contains(error_of(path), "bad.csv:2: column 'head_py' is NaN")) << error_of(path);

  broken = rows;
  broken.replace(broken.find("1.5"), 3, "-inf");
  sage::test::write_bytes(path, kHeader + broken);
  EXPECT_TRUE(contains(error_of(path), "bad.csv:2: column 'head_py' is infinite")) << error_of(path);

  sage::test::write_bytes(path, kHeader + std::string("0,1,2\n"));
  EXPECT_TRUE(contains(error_of(path), "bad.csv:2: 3 fields, expected 22")) << error_of(path);

  sage::test::write_bytes(path, kHeader + row(0, {0, 0, 0}));
  EXPECT_TRUE(contains(error_of(path), "1 frame; a recording needs at least 2")) << error_of(path);

  sage::test::write_bytes(path, "");
  EXPECT_TRUE(contains(error_of(path), "no header row")) << error_of(path);
}

TEST(Recording, RejectsTimestampsGoingBackwardsOrRepeating) {
  TempDir dir;
  auto path = dir.file("t.csv");
  sage::test::write_bytes(path, kHeader + row(0, {0, 0, 0}) + row(0.1, {0, 0, 0}) + row(0.05, {0, 0, 0}));
  EXPECT_TRUE(contains(error_of(path), "t.csv:4: timestamp 0.05 goes backwards (0.1 at")) << error_of(path);
  sage::test::write_bytes(path, kHeader + row(0, {0, 0, 0}) + row(0, {0, 0, 0}));
  EXPECT_TRUE(contains(error_of(path), "t.csv:3: timestamp 0 repeats")) << error_of(path);
  // milliseconds instead of seconds
  sage::test::write_bytes(path, kHeader + row(0, {0, 0, 0}) + row(16.7, {0, 0, 0}) + row(33.3, {0, 0, 0}));
  EXPECT_TRUE(contains(error_of(path), "timestamps must be in seconds")) << error_of(path);
}

TEST(Recording, NormalisesNonUnitQuaternionsWithAWarning) {
  TempDir dir;
  auto path = dir.file("q.csv");
  const double s = std::sin(M_PI / 8), c = std::cos(M_PI / 8);  // 45 deg about z
  std::string body;
  for (int i = 0; i < 25; ++i) body += row(i / 60.0, {0, 0, 0}, {0, 0, 2 * s, 2 * c});
  sage::test::write_bytes(path, kHeader + body);
  auto rec = read_recording(path);
  EXPECT_TRUE(has_warning(rec, "q.csv:2: head quaternion has norm 2 (normalised; 24 more rows"));
  auto expected = geo::axis_angle_to_matrix(at::tensor({0.0, 0.0, M_PI / 4}, at::kDouble));
  EXPECT_TRUE(at::allclose(rec.rotations[10][1], expected, 1e-9, 1e-9));

  sage::test::write_bytes(path, kHeader + row(0, {0, 0, 0}, {0, 0, 0, 0}) + row(1, {0, 0, 0}));
  EXPECT_TRUE(contains(error_of(path), "q.csv:2: head quaternion is zero")) << error_of(path);
}

TEST(Recording, Resamples30FpsTo60) {
  TempDir dir;
  auto path = dir.file("r.csv");
  // position moves linearly, rotation turns about z at 1 rad/s
  std::string body;
  for (int i = 0; i < 31; ++i) {
    double t = i / 30.0;
    body += row(t, {t, 2 * t, 3 * t}, {0, 0, std::sin(t / 2), std::cos(t / 2)});
  }
  sage::test::write_bytes(path, kHeader + body);
  auto rec = read_recording(path);
  EXPECT_TRUE(rec.resampled);
  EXPECT_NEAR(rec.source_fps, 30, 1e-6);
  ASSERT_EQ(rec.num_frames(), 61);
  EXPECT_TRUE(has_warning(rec, "resampled from 30 fps to 60 fps (31 -> 61 frames)"));
  for (int k : {0, 1, 7, 33, 60}) {
    double t = k / 60.0;
    EXPECT_NEAR(rec.positions[k][0][0].item<double>(), t, 1e-9) << k;
    EXPECT_NEAR(rec.positions[k][0][2].item<double>(), 3 * t, 1e-9) << k;
    auto expected = geo::axis_angle_to_matrix(at::tensor({0.0, 0.0, t}, at::kDouble));
    EXPECT_TRUE(at::allclose(rec.rotations[k][2], expected, 1e-9, 1e-9)) << k;
  }
}

// A last timestamp written with 6 decimals (0.9999997 for 1 s) is a few tenths of a microsecond
// short of its tick: the recording keeps that tick, as the tracker does
// (engine::kTickToleranceSeconds).
TEST(Recording, ATimestampJustShortOfItsTickLandsOnIt) {
  TempDir dir;
  auto path = dir.file("r.csv");
  std::string body;
  for (int i = 0; i < 30; ++i) body += row(i / 30.0, {i / 30.0, 0, 0});
  body += row(1.0 - 3e-7, {1, 0, 0});
  sage::test::write_bytes(path, kHeader + body);
  auto rec = read_recording(path);
  ASSERT_EQ(rec.num_frames(), 61);
  EXPECT_NEAR(rec.positions[60][0][0].item<double>(), 1.0, 1e-9);
}

TEST(Recording, WarnsOnGapsAndFillsThem) {
  TempDir dir;
  auto path = dir.file("g.csv");
  std::string body;
  for (int i = 0; i < 40; ++i)
    if (i < 10 || i >= 20) body += row(i / 60.0, {i * 0.01, 0, 0});
  sage::test::write_bytes(path, kHeader + body);
  auto rec = read_recording(path);
  EXPECT_TRUE(has_warning(rec, "g.csv:12: gap of 0.183333 s before this frame"));
  ASSERT_EQ(rec.num_frames(), 40);
  EXPECT_NEAR(rec.positions[15][0][0].item<double>(), 0.15, 1e-9);
}

// A gap longer than max_gap_seconds is not interpolated (an hour would be 216,000 frames): the
// recording splits into segments, each uniform on its own, with the gap reported.
TEST(Recording, LongGapsSplitIntoSegments) {
  TempDir dir;
  auto path = dir.file("long.csv");
  std::string body;
  for (int i = 0; i < 30; ++i) body += row(i / 60.0, {i * 0.01, 0, 0});
  for (int i = 0; i < 30; ++i) body += row(3600.0 + i / 30.0, {1 + i * 0.02, 0, 0});  // 30 fps
  body += row(1e9, {5, 0, 0});  // one lone row after a huge gap: one frame of its own
  sage::test::write_bytes(path, kHeader + body);
  auto rec = read_recording(path);
  EXPECT_EQ(rec.segment_starts, (std::vector<int64_t>{0, 30, 30 + 59}));
  ASSERT_EQ(rec.num_frames(), 30 + 59 + 1);  // the 30 fps segment resampled: 29/30 s at 60 fps
  EXPECT_TRUE(rec.resampled);
  EXPECT_TRUE(has_warning(rec,
                          "long.csv:32: gap of 3599.52 s, longer than 0.5 s: the motion restarts "
                          "here (a new segment from output frame 30)"))
      << rec.warnings.front();
  EXPECT_TRUE(has_warning(rec, "a new segment from output frame 89"));
  EXPECT_NEAR(rec.positions[29][0][0].item<double>(), 0.29, 1e-9);
  EXPECT_NEAR(rec.positions[30][0][0].item<double>(), 1.0, 1e-9);
  EXPECT_NEAR(rec.positions[31][0][0].item<double>(), 1.01, 1e-9);  // halfway to 1.02
  EXPECT_NEAR(rec.positions[89][0][0].item<double>(), 5.0, 1e-9);

  RecordingOptions bad;
  bad.max_gap_seconds = std::nan("");
  EXPECT_TRUE(contains(error_of(path, bad), "max_gap_seconds must be a positive number"));
}

TEST(Recording, WarnsWhenShorterThanTheWindow) {
  TempDir dir;
  auto path = dir.file("s.csv");
  sage::test::write_bytes(path, kHeader + uniform_rows(12, 60));
  auto rec = read_recording(path);
  EXPECT_EQ(rec.num_frames(), 12);
  EXPECT_TRUE(has_warning(rec, "12 frames, shorter than the model window of 20"));
}

TEST(RecordingFrames, OpenXrIdentityHeadIsUprightFacingPlusY) {
  // OpenXR identity: looking along -z, y up. In AMASS (z-up) that is facing +y; the SMPL head's
  // axes (left, up, forward) become the columns (-1,0,0), (0,0,1), (0,1,0).
  auto R = rotation_to_amass(at::eye(3, at::kDouble), engine::World::OpenXR);
  EXPECT_TRUE(at::allclose(R, columns({-1, 0, 0}, {0, 0, 1}, {0, 1, 0})));
  auto p = position_to_amass(at::tensor({1.0, 2.0, 3.0}, at::kDouble), engine::World::OpenXR);
  EXPECT_TRUE(at::allclose(p, at::tensor({1.0, -3.0, 2.0}, at::kDouble)));
}

TEST(RecordingFrames, OpenXrTurnLeftFacesMinusX) {
  // +90 deg about OpenXR's y turns the view from -z to -x: in AMASS forward (-1,0,0), up z,
  // left = up x forward = (0,-1,0).
  auto turn = geo::axis_angle_to_matrix(at::tensor({0.0, M_PI / 2, 0.0}, at::kDouble));
  auto R = rotation_to_amass(turn, engine::World::OpenXR);
  EXPECT_TRUE(at::allclose(R, columns({0, -1, 0}, {0, 0, 1}, {-1, 0, 0}), 1e-9, 1e-9));
}

TEST(RecordingFrames, UnityIdentityAndTurnRight) {
  // Unity identity: looking along +z, y up, x right (left-handed). AMASS: forward (0,-1,0),
  // up z, left (1,0,0).
  auto R = rotation_to_amass(at::eye(3, at::kDouble), engine::World::Unity);
  EXPECT_TRUE(at::allclose(R, columns({1, 0, 0}, {0, 0, 1}, {0, -1, 0})));
  auto p = position_to_amass(at::tensor({1.0, 2.0, 3.0}, at::kDouble), engine::World::Unity);
  EXPECT_TRUE(at::allclose(p, at::tensor({-1.0, -3.0, 2.0}, at::kDouble)));
  // Unity's Quaternion.Euler(0, 90, 0) = (x 0, y sin45, z 0, w cos45) turns right: forward +z -> +x.
  auto q = at::tensor({std::cos(M_PI / 4), 0.0, std::sin(M_PI / 4), 0.0}, at::kDouble);  // w,x,y,z
  auto turned = rotation_to_amass(geo::quaternion_to_matrix(q), engine::World::Unity);
  // Unity +x (right of the start pose) is AMASS -x, so forward (-1,0,0), up z and
  // left = up x forward = (0,-1,0).
  EXPECT_TRUE(at::allclose(turned, columns({0, -1, 0}, {0, 0, 1}, {-1, 0, 0}), 1e-9, 1e-9));
  EXPECT_NEAR(at::det(turned).item<double>(), 1.0, 1e-12);
}

TEST(RecordingFrames, AmassIsPassedThrough) {
  auto R = geo::axis_angle_to_matrix(at::tensor({0.3, -0.2, 0.9}, at::kDouble));
  EXPECT_TRUE(at::allclose(rotation_to_amass(R, engine::World::Amass), R));
}

TEST(RecordingFrames, UnityCsvComesOutInTheAmassFrame) {
  TempDir dir;
  auto path = dir.file("u.csv");
  std::string body;
  for (int i = 0; i < 3; ++i) body += row(i / 60.0, {0.2, 1.7, 0.5});
  sage::test::write_bytes(path, kHeader + body);
  RecordingOptions options;
  options.frame = engine::World::Unity;
  auto rec = read_recording(path, options);
  EXPECT_TRUE(at::allclose(rec.positions[1][0], at::tensor({-0.2, -0.5, 1.7}, at::kDouble)));
  EXPECT_TRUE(at::allclose(rec.rotations[1][0], columns({1, 0, 0}, {0, 0, 1}, {0, -1, 0})));
  EXPECT_EQ(engine::parse_world("OpenXR", "x"), engine::World::OpenXR);
  EXPECT_THROW(engine::parse_world("blender", "x"), sage::Error);
}

TEST(Recording, CsvWriterRoundTrips) {
  TempDir dir;
  auto path = dir.file("w.csv");
  const int64_t T = 9;
  auto aa = at::rand({T, 3, 3}, at::kDouble) - 0.5;
  auto R = geo::axis_angle_to_matrix(aa * 2);
  auto p = at::rand({T, 3, 3}, at::kDouble);
  write_recording_csv(path, R, p, 60);
  auto rec = read_recording(path);
  EXPECT_FALSE(rec.resampled);
  EXPECT_TRUE(at::allclose(rec.rotations, R, 1e-7, 1e-7));
  EXPECT_TRUE(at::allclose(rec.positions, p, 1e-8, 1e-8));
}

}  // namespace
}  // namespace sage::io
