// The camera and scene against hand projection, motions from sequences / predictions / BVH, and
// whole renders to PNG and GIF read back by independent decoders.
#include <gtest/gtest.h>

#include <cmath>

#include "geometry/skeleton.h"
#include "image_decoders.h"
#include "io/bvh.h"
#include "render/render.h"
#include "render/scene.h"
#include "render_fixtures.h"
#include "sage/error.h"
#include "test_util.h"

using namespace sage::render;

namespace {

Motion fixed_motion(std::vector<std::array<float, 3>> joints, std::vector<int> parents) {
  Motion m;
  m.label = "fixed";
  m.joints = at::empty({1, int64_t(joints.size()), 3}, at::kFloat);
  for (size_t j = 0; j < joints.size(); ++j)
    for (int k = 0; k < 3; ++k) m.joints[0][j][k] = joints[j][k];
  m.parents = std::move(parents);
  return m;
}

bool blue_dominant(Rgb c) { return c.b > c.r + 60 && c.b > c.g + 30; }
bool orange_dominant(Rgb c) { return c.r > c.b + 80 && c.r > c.g + 30; }

}  // namespace

TEST(Camera, ProjectsLikeAPinholeLookingAlongTheView) {
  Camera cam({0, -2, 1}, {0, 0, 1}, 40, 200, 160);
  const double f = 80 / std::tan(20 * M_PI / 180);
  auto p = cam.project({0.5, 0, 1.3});
  EXPECT_NEAR(p.x, 100 + f * 0.5 / 2, 1e-9);
  EXPECT_NEAR(p.y, 80 - f * 0.3 / 2, 1e-9);
  EXPECT_NEAR(p.depth, 2, 1e-12);
  EXPECT_TRUE(p.visible);
  EXPECT_FALSE(cam.project({0, -3, 1}).visible);  // behind the camera
}

TEST(Scene, KnownPoseLandsWhereHandProjectionSays) {
  // Two joints joined by a bone, and a lone joint up and to the right; camera 2 m away.
  Motion m = fixed_motion({{0, 0, 1}, {0.5f, 0, 1}, {0.3f, 0, 1.4f}}, {-1, 0, -1});
  const Rgb colour{45, 105, 200};
  const int W = 200, H = 160;
  Camera cam({0, -2, 1}, {0, 0, 1}, 40, W, H);
  SceneStyle style;
  Image img(W, H);
  draw_scene(img, cam, {{&m, colour, 0}}, 0.0, style);

  const double f = 80 / std::tan(20 * M_PI / 180);
  auto pixel_of = [&](double x, double z) {
    return std::pair<int, int>(int(std::floor(100 + f * x / 2)), int(std::floor(80 - f * (z - 1) / 2)));
  };
  auto [x1, y1] = pixel_of(0.5, 1);
  auto [x2, y2] = pixel_of(0.3, 1.4);
  EXPECT_EQ(img.at(x1, y1), colour) << x1 << "," << y1;  // joint discs are filled flat
  EXPECT_EQ(img.at(x2, y2), colour) << x2 << "," << y2;
  auto [xb, yb] = pixel_of(0.25, 1);  // halfway along the bone
  EXPECT_TRUE(blue_dominant(img.at(xb, yb)));

  // Background: the sky gradient where nothing is drawn (above the horizon, off the bodies).
  auto sky = [&](int y) { return mix(style.sky_top, style.sky_bottom, double(y) / (H - 1)); };
  for (auto [x, y] : {std::pair<int, int>{x2, y2 - 15}, {x2 + 15, y2}, {20, 20}, {x1, y1 - 12}, {180, 60}})
    EXPECT_EQ(img.at(x, y), sky(y)) << x << "," << y;
  // Nothing at the mirrored spot of the lone joint.
  EXPECT_FALSE(blue_dominant(img.at(2 * 100 - x2, y2)));
}

TEST(Scene, TrackedPointsAreRingedInTheMarkerColour) {
  Motion m = fixed_motion({{0, 0, 1}}, {-1});
  m.tracked = {0};
  Camera cam({0, -2, 1}, {0, 0, 1}, 40, 200, 160);
  SceneStyle style;
  Image img(200, 160);
  draw_scene(img, cam, {{&m, {45, 105, 200}, 0}}, 0.0, style, &m, 0);
  // The ring's radius: max(7, 2.2 * joint radius in pixels), straight above the centre.
  const double f = 80 / std::tan(20 * M_PI / 180);
  double r = std::max(7.0, 2.2 * f * style.joint_radius / 2);
  EXPECT_EQ(img.at(100, int(std::floor(80 - r))), style.marker);
}

TEST(Scene, FollowCameraKeepsTheBodyInViewAndMovesWithIt) {
  auto sequence = sage::test::walking_sequence(120);
  Motion m = motion_from_sequence(sequence);
  auto path = follow_camera(m, floor_height(m), 16.0 / 9);
  ASSERT_EQ(path.targets.size(), 120u);
  for (int t : {0, 60, 119}) {
    Camera cam = path.at(t, 320, 180);
    for (int j = 0; j < 22; ++j) {
      float* p = m.joints[t][j].data_ptr<float>();
      auto q = cam.project({p[0], p[1], p[2]});
      EXPECT_TRUE(q.visible);
      EXPECT_GT(q.x, 0);
      EXPECT_LT(q.x, 320);
      EXPECT_GT(q.y, 0);
      EXPECT_LT(q.y, 180);
    }
  }
  // The body walks 1.2 m/s along -y; the target follows (smoothed).
  EXPECT_LT(path.targets[119].y, path.targets[0].y - 1.0);
  // It looks at the front of the body: the walker faces -y, so the camera is on that side.
  EXPECT_LT(path.eyes[60].y, path.targets[60].y);
}

TEST(Motion, SidesFromJointNames) {
  EXPECT_EQ(side_from_name("l_hip"), 1);
  EXPECT_EQ(side_from_name("r_wrist"), -1);
  EXPECT_EQ(side_from_name("LeftArm"), 1);
  EXPECT_EQ(side_from_name("mixamorig:RightHand"), -1);
  EXPECT_EQ(side_from_name("Hand_L"), 1);
  EXPECT_EQ(side_from_name("LHipJoint"), 1);
  EXPECT_EQ(side_from_name("lowerback"), 0);
  EXPECT_EQ(side_from_name("Root"), 0);
  EXPECT_EQ(side_from_name("head"), 0);
}

TEST(Motion, SequenceAndPredictionPlacedByTheHead) {
  auto sequence = sage::test::walking_sequence(30);
  Motion truth = motion_from_sequence(sequence);
  EXPECT_EQ(truth.num_frames(), 30);
  EXPECT_EQ(truth.tracked, (std::vector<int>{15, 20, 21}));
  EXPECT_EQ(truth.head, 15);
  EXPECT_EQ(truth.sides[1], 1);
  EXPECT_EQ(truth.sides[2], -1);
  EXPECT_EQ(truth.sides[0], 0);

  // The ground truth's own rotations, placed by the head, give the ground truth back.
  Motion same = motion_from_prediction(sequence, sequence.rotation_local, "gt.npy");
  EXPECT_TRUE(at::allclose(same.joints, truth.joints, 0, 1e-4));
  auto axis_angle = at::cat({sequence.root_orient, sequence.pose_body}, 1);
  Motion from_aa = motion_from_prediction(sequence, axis_angle, "aa.npy");
  EXPECT_TRUE(at::allclose(from_aa.joints, truth.joints, 0, 1e-4));

  // A prediction with the legs still: the head sits on the observed head, the feet differ.
  auto still = sequence.rotation_local.clone().view({30, 22, 6});
  still.select(1, 1).copy_(still.select(1, 3));  // l_hip as spine1 (identity)
  Motion moved = motion_from_prediction(sequence, still.view({30, 132}), "still.npy");
  EXPECT_TRUE(at::allclose(moved.joints.select(1, 15), truth.joints.select(1, 15), 0, 1e-4));
  EXPECT_FALSE(at::allclose(moved.joints.select(1, 10), truth.joints.select(1, 10), 0, 1e-3));

  try {
    motion_from_prediction(sequence, at::zeros({29, 132}), "short.npy");
    FAIL();
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("short.npy"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("29 frames"), std::string::npos) << e.what();
  }
  EXPECT_THROW(motion_from_prediction(sequence, at::zeros({30, 100}), "w.npy"), sage::Error);
  auto bad = sequence.rotation_local.clone();
  bad[3][0] = NAN;
  EXPECT_THROW(motion_from_prediction(sequence, bad, "nan.npy"), sage::Error);
}

TEST(Motion, BvhTurnedZUpAndScaledToMetres) {
  // A y-up stick figure in centimetres with a naming no joint map knows: scaled to 1.7 m.
  const std::string text = R"(HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Neck
  {
    OFFSET 0 50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 20 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 10 0
      }
    }
  }
  JOINT LeftLeg
  {
    OFFSET 10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftFoot
    {
      OFFSET 0 -90 0
      CHANNELS 3 Zrotation Xrotation Yrotation
    }
  }
  JOINT RightLeg
  {
    OFFSET -10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightFoot
    {
      OFFSET 0 -90 0
      CHANNELS 3 Zrotation Xrotation Yrotation
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
0 90 30 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
)";
  auto bvh = sage::io::parse_bvh(text, "stick.bvh");
  Motion m = motion_from_bvh(bvh, "stick.bvh", "stick");
  ASSERT_EQ(m.num_joints(), 7);
  EXPECT_NEAR(m.fps, 30, 1e-3);
  EXPECT_EQ(m.head, 2);
  EXPECT_TRUE(m.tracked.empty());  // a BVH carries no tracking to ring
  EXPECT_EQ(m.sides, (std::vector<int>{0, 0, 0, 1, 1, -1, -1}));
  const double scale = 1.7 / 160;  // head joint 70 cm above the hips, feet 90 cm below
  auto j = m.joints;
  EXPECT_NEAR(j[0][2][2].item<double>() - j[0][4][2].item<double>(), 1.7, 1e-4);  // z up
  EXPECT_NEAR(j[0][0][2].item<double>(), 90 * scale, 1e-4);
  // Frame 1 moved 30 cm along the file's +z, which is -y once turned z-up.
  EXPECT_NEAR(j[1][0][1].item<double>() - j[0][0][1].item<double>(), -30 * scale, 1e-4);
}

TEST(Motion, BvhPlaceholderRootThatStaysPutIsDropped) {
  // Bandai-Namco style: a static root at the origin; Hips, its child, carries the motion.
  const std::string text = R"(HIERARCHY
ROOT joint_Root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Hips
  {
    OFFSET 0 0 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 80 0
      CHANNELS 3 Zrotation Xrotation Yrotation
    }
    JOINT Foot_L
    {
      OFFSET 10 -90 0
      CHANNELS 3 Zrotation Xrotation Yrotation
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 0 0 0 0 95 0 0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 0 95 40 0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 0 95 80 0 0 0 0 0 0 0 0 0
)";
  Motion m = motion_from_bvh(sage::io::parse_bvh(text, "placeholder.bvh"), "placeholder.bvh", "p");
  ASSERT_EQ(m.num_joints(), 3);
  EXPECT_EQ(m.parents, (std::vector<int>{-1, 0, 0}));
  EXPECT_EQ(m.head, 1);
  EXPECT_EQ(m.sides, (std::vector<int>{0, 0, 1}));
  // The body walks along the file's +z (-y turned), so the camera follows Hips, not the origin.
  EXPECT_LT(m.joints[2][0][1].item<double>(), m.joints[0][0][1].item<double>() - 0.5);
}

TEST(Render, PngOfAPredictionBesideItsGroundTruth) {
  SKIP_WITHOUT_PYTHON();
  sage::test::TempDir dir;
  auto sequence = sage::test::walking_sequence(40);
  std::vector<Motion> motions{motion_from_sequence(sequence),
                              motion_from_prediction(sequence, sequence.rotation_local, "p")};
  RenderOptions options;
  options.width = 400;
  options.height = 240;
  std::string path = dir.file("still.png");
  render_to_file(motions, path, options);
  auto png = sage::test::decode_png_with_python(path);
  ASSERT_TRUE(png.ok);
  ASSERT_EQ(png.width, 400);
  ASSERT_EQ(png.height, 240);
  // Ground truth (blue) in the left panel only, the prediction (orange) in the right only.
  int blue_left = 0, blue_right = 0, orange_left = 0, orange_right = 0;
  for (int y = 0; y < 240; ++y)
    for (int x = 0; x < 400; ++x) {
      Rgb c{png.at(x, y, 0), png.at(x, y, 1), png.at(x, y, 2)};
      (x < 200 ? blue_left : blue_right) += blue_dominant(c);
      (x < 200 ? orange_left : orange_right) += orange_dominant(c);
    }
  EXPECT_GT(blue_left, 200);
  EXPECT_GT(orange_right, 200);
  EXPECT_LT(orange_left, 10);
  EXPECT_LT(blue_right, 10);
}

TEST(Render, ComparisonGifHasOneFramePerStrideAndRealTimeDelays) {
  sage::test::TempDir dir;
  auto sequence = sage::test::walking_sequence(60);  // 1 s at 60 fps
  RenderOptions options;
  options.width = 240;
  options.height = 160;
  std::string path = dir.file("compare.gif");
  render_comparison_gif(sequence, sequence.rotation_local, path, options);
  auto gif = sage::test::decode_gif(sage::test::read_bytes(path));
  ASSERT_EQ(gif.error, "");
  EXPECT_EQ(gif.width, 240);
  EXPECT_EQ(gif.height, 160);
  EXPECT_TRUE(gif.loops);
  ASSERT_EQ(gif.frames.size(), 20u);  // automatic stride 3: 20 fps
  int total = 0;
  for (const auto& f : gif.frames) total += f.delay_cs;
  EXPECT_EQ(total, 100);

  options.stride = 6;
  options.begin = 12;
  options.end = 48;
  render_comparison_gif(sequence, sequence.rotation_local, path, options);
  gif = sage::test::decode_gif(sage::test::read_bytes(path));
  ASSERT_EQ(gif.error, "");
  EXPECT_EQ(gif.frames.size(), 6u);
  EXPECT_EQ(gif.frames[0].delay_cs, 10);
}

TEST(Render, BadRangesFormatsAndSizesFailClearly) {
  sage::test::TempDir dir;
  auto sequence = sage::test::walking_sequence(20);
  std::vector<Motion> motions{motion_from_sequence(sequence)};
  RenderOptions o;
  o.width = 160;
  o.height = 120;
  auto message = [&](const std::string& path, RenderOptions opts) {
    try {
      render_to_file(motions, path, opts);
    } catch (const sage::Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  RenderOptions range = o;
  range.begin = 10, range.end = 30;
  EXPECT_NE(message(dir.file("a.gif"), range).find("20 frames"), std::string::npos);
  RenderOptions frame = o;
  frame.frame = 25;
  EXPECT_NE(message(dir.file("a.png"), frame).find("frame 25"), std::string::npos);
  EXPECT_NE(message(dir.file("a.jpg"), o).find("unsupported"), std::string::npos);
  RenderOptions tiny = o;
  tiny.width = 4;
  EXPECT_NE(message(dir.file("a.png"), tiny).find("size"), std::string::npos);
  EXPECT_FALSE(std::filesystem::exists(dir.file("a.gif")));
}
