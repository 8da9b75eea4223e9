// The `sage view` page: self-contained (three.js inside, no URL fetched), its data intact, and,
// where Debian's chromium is installed, drawn by a headless browser (skipped otherwise).
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <filesystem>

#include "image_decoders.h"
#include "render/viewer.h"
#include "render_fixtures.h"
#include "sage/error.h"
#include "test_util.h"

using namespace sage::render;

namespace {

std::vector<Motion> truth_and_prediction() {
  auto sequence = sage::test::walking_sequence(90);
  auto still = sequence.rotation_local.clone().view({90, 22, 6});
  still.select(1, 1).copy_(still.select(1, 3));  // the left leg does not swing
  return {motion_from_sequence(sequence),
          motion_from_prediction(sequence, still.view({90, 132}), "still.npy")};
}

std::string embedded_json(const std::string& page) {
  const std::string open = "<script type=\"application/json\" id=\"sage-data\">";
  size_t a = page.find(open);
  if (a == std::string::npos) return "";
  a += open.size();
  return page.substr(a, page.find("</script>", a) - a);
}

size_t count(const std::string& s, const std::string& what) {
  size_t n = 0;
  for (size_t i = 0; (i = s.find(what, i)) != std::string::npos; i += what.size()) ++n;
  return n;
}

}  // namespace

TEST(Viewer, Base64MatchesTheStandardVectors) {
  EXPECT_EQ(base64_encode("", 0), "");
  EXPECT_EQ(base64_encode("f", 1), "Zg==");
  EXPECT_EQ(base64_encode("fo", 2), "Zm8=");
  EXPECT_EQ(base64_encode("foo", 3), "Zm9v");
  EXPECT_EQ(base64_encode("foobar", 6), "Zm9vYmFy");
  const unsigned char high[] = {0xff, 0xfe, 0x00};
  EXPECT_EQ(base64_encode(high, 3), "//4A");
}

TEST(Viewer, PageIsSelfContainedAndCarriesTheMotions) {
  auto motions = truth_and_prediction();
  motions[1].label = "tricky </script> label";
  std::string page = viewer_html(motions, {"a <title>", Layout::kSide});

  EXPECT_EQ(page.find("@SAGE_"), std::string::npos);         // every placeholder filled
  EXPECT_NE(page.find("WebGLRenderer"), std::string::npos);  // three.js inlined
  EXPECT_EQ(count(page, "<script"), 3u);
  EXPECT_EQ(count(page, "</script>"), 3u);  // the label cannot close an element
  EXPECT_NE(page.find("<title>a &lt;title&gt;</title>"), std::string::npos);
  // Nothing is loaded from elsewhere: no script, style sheet or image sources.
  for (const char* tag : {"<script", "<link", "<img"})
    for (size_t i = 0; (i = page.find(tag, i)) != std::string::npos; ++i) {
      std::string element = page.substr(i, page.find('>', i) - i);
      EXPECT_EQ(element.find("src="), std::string::npos) << element;
      EXPECT_EQ(element.find("href="), std::string::npos) << element;
    }

  auto data = nlohmann::json::parse(embedded_json(page));
  EXPECT_EQ(data["frames"], 90);
  EXPECT_EQ(data["layout"], "side");
  ASSERT_EQ(data["tracks"].size(), 2u);
  EXPECT_EQ(data["tracks"][0]["label"], "ground truth");
  EXPECT_EQ(data["tracks"][1]["label"], "tricky </script> label");
  EXPECT_EQ(data["tracks"][0]["tracked"], (std::vector<int>{15, 20, 21}));
  EXPECT_EQ(data["tracks"][0]["parents"].size(), 22u);
  const auto& m = motions[0];
  EXPECT_EQ(data["tracks"][0]["positions"],
            base64_encode(m.joints.data_ptr<float>(), m.joints.numel() * sizeof(float)));
  EXPECT_EQ(data["follow"].get<std::string>().size(), (90 * 3 * 4 + 2) / 3 * 4);
}

TEST(Viewer, HeadlessChromiumDrawsBothSkeletons) {
  const std::string chromium = "/usr/bin/chromium";
  if (!std::filesystem::exists(chromium))
    GTEST_SKIP() << "Debian's chromium is not installed (apt-get install chromium)";
  SKIP_WITHOUT_PYTHON();
  sage::test::TempDir dir;
  std::string page = dir.file("page.html"), shot = dir.file("shot.png");
  write_viewer(page, truth_and_prediction(), {"test", Layout::kSide});
  auto result =
      sage::test::run_command("timeout 120 " + chromium +
                              " --headless --no-sandbox --disable-gpu --disable-background-networking"
                              " --disable-component-update --disable-sync --no-first-run --user-data-dir=" +
                              dir.file("profile") + " --virtual-time-budget=3000 --screenshot=" + shot +
                              " --window-size=800,600 file://" + page);
  ASSERT_TRUE(std::filesystem::exists(shot)) << result.out;
  auto png = sage::test::decode_png_with_python(shot);
  ASSERT_TRUE(png.ok);
  ASSERT_EQ(png.width, 800);
  // Lit, the skeleton colours vary in brightness but keep their hue: blue ground truth
  // (45,105,200) and orange prediction (225,100,25). The page itself is gray.
  int blue = 0, orange = 0;
  for (int y = 0; y < png.height; ++y)
    for (int x = 0; x < png.width; ++x) {
      int r = png.at(x, y, 0), g = png.at(x, y, 1), b = png.at(x, y, 2);
      blue += b > r + 50 && b > g + 25;
      orange += r > b + 80 && r > g + 30;
    }
  EXPECT_GT(blue, 300) << result.out;
  EXPECT_GT(orange, 300) << result.out;
}
