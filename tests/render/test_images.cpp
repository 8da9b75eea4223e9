// The rasteriser's primitives and font, PNG (decoded by an independent zlib-only Python
// reader) and GIF (decoded by the LZW decoder in image_decoders.h).
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "image_decoders.h"
#include "render/codecs.h"
#include "render/raster.h"
#include "sage/error.h"
#include "test_util.h"

using namespace sage::render;

namespace {

const Rgb kWhite{255, 255, 255}, kRed{220, 30, 30}, kBlue{30, 60, 220};

// An image with structure and noise, so every PNG filter and many LZW codes get used.
Image pattern_image(int w, int h, unsigned seed) {
  Image img(w, h);
  std::mt19937 rng(seed);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      img.set(x, y, {uint8_t(x * 255 / w), uint8_t(y * 255 / h), uint8_t(rng() % 256)});
  return img;
}

}  // namespace

TEST(Raster, DiscCoversItsInsideAndNothingFarOutside) {
  Image img(40, 40, kWhite);
  fill_disc(img, 20, 20, 6, kRed);
  EXPECT_EQ(img.at(20, 20), kRed);    // pixel centre (20.5, 20.5), well inside
  EXPECT_EQ(img.at(24, 20), kRed);    // 4.5 px from the centre
  EXPECT_EQ(img.at(28, 20), kWhite);  // 8.5 px away
  EXPECT_EQ(img.at(20, 12), kWhite);
  // The edge pixel (distance 6.0 from the centre, on the rim) is about half covered.
  Rgb edge = img.at(25, 19);  // centre (25.5, 19.5): distance 5.52, coverage ~0.98
  EXPECT_LT(edge.g, 60);
  Rgb rim = img.at(26, 20);  // centre (26.5, 20.5): distance 6.52, coverage ~0
  EXPECT_GT(rim.g, 200);
}

TEST(Raster, ThickLineIsAntiAliasedAcrossItsWidth) {
  Image img(60, 30, kWhite);
  draw_line(img, 10, 15, 50, 15, 6, kBlue);  // covers y in [12, 18]
  EXPECT_EQ(img.at(30, 14), kBlue);
  EXPECT_EQ(img.at(30, 16), kBlue);
  EXPECT_EQ(img.at(30, 22), kWhite);
  EXPECT_EQ(img.at(30, 8), kWhite);
  // Round caps: 2 px beyond the end still inside, 5 px beyond outside.
  EXPECT_EQ(img.at(51, 15), kBlue);
  EXPECT_EQ(img.at(56, 15), kWhite);
  // Partial coverage at the boundary: the row whose centre sits on the edge is a blend.
  Rgb edge = img.at(30, 11);  // centre 11.5, edge at 12: coverage 0
  Rgb half = img.at(30, 12);  // centre 12.5: 0.5 px inside -> coverage 1
  EXPECT_EQ(edge, kWhite);
  EXPECT_EQ(half, kBlue);
  Image soft(60, 30, kWhite);
  draw_line(soft, 10, 15.3, 50, 15.3, 3, kBlue);  // edge at 13.8: pixel 13 is 0.3 covered
  Rgb blended = soft.at(30, 13);
  EXPECT_GT(blended.r, kBlue.r);
  EXPECT_LT(blended.r, 255);
}

TEST(Raster, DrawingOutsideTheImageIsClipped) {
  Image img(10, 10, kWhite);
  draw_line(img, -100, -100, 200, 300, 5, kRed);
  fill_disc(img, -50, 5, 52, kRed);
  fill_disc(img, 1e9, 1e9, 3, kRed);
  draw_line(img, NAN, 0, 5, 5, 3, kRed);
  EXPECT_EQ(img.at(9, 0), kWhite);  // outside the big disc and the line
  EXPECT_EQ(img.at(0, 5), kRed);
}

TEST(Raster, TextUsesTheFiveBySevenFont) {
  Image img(20, 10, kWhite);
  draw_text(img, 1, 1, "1", kRed);
  // '1': rows 04 0C 04 04 04 04 0E -> column 2 is set in every row, column 0 only in the last.
  for (int row = 0; row < 7; ++row) EXPECT_EQ(img.at(1 + 2, 1 + row), kRed) << row;
  EXPECT_EQ(img.at(1 + 0, 1 + 0), kWhite);
  EXPECT_EQ(img.at(1 + 1, 1 + 6), kRed);
  EXPECT_EQ(img.at(1 + 4, 1 + 3), kWhite);
  EXPECT_EQ(text_width("ab", 2), (2 * 6 - 1) * 2);
  Image scaled(20, 20, kWhite);
  draw_text(scaled, 0, 0, "1", kRed, 2);
  EXPECT_EQ(scaled.at(4, 0), kRed);
  EXPECT_EQ(scaled.at(5, 1), kRed);
  EXPECT_EQ(scaled.at(6, 0), kWhite);
}

TEST(Png, DecodesToTheSamePixelsWithAZlibOnlyReader) {
  SKIP_WITHOUT_PYTHON();
  sage::test::TempDir dir;
  Image img = pattern_image(67, 41, 3);
  fill_disc(img, 30, 20, 9, kRed);
  std::string path = dir.file("pattern.png");
  write_png(path, img);
  auto decoded = sage::test::decode_png_with_python(path);
  ASSERT_TRUE(decoded.ok);
  ASSERT_EQ(decoded.width, 67);
  ASSERT_EQ(decoded.height, 41);
  EXPECT_TRUE(decoded.rgb == img.rgb());
}

TEST(Png, EmptyImageIsAnError) { EXPECT_THROW(encode_png(Image()), sage::Error); }

TEST(Gif, StructureFramesDelaysAndLoopDecode) {
  std::vector<Rgb> palette = make_palette({kRed, kBlue});
  ASSERT_LE(palette.size(), 255u);
  GifEncoder gif(48, 32, palette);
  Image a(48, 32, kWhite), b(48, 32, kWhite);
  fill_disc(a, 10, 10, 6, kRed);
  fill_disc(b, 30, 20, 6, kBlue);
  gif.add_frame(a, 4);
  gif.add_frame(b, 3);
  gif.add_frame(b, 5);  // unchanged: stored as one transparent pixel
  EXPECT_EQ(gif.frame_count(), 3);
  std::string bytes = gif.finish();

  auto g = sage::test::decode_gif(bytes);
  ASSERT_EQ(g.error, "");
  EXPECT_EQ(g.width, 48);
  EXPECT_EQ(g.height, 32);
  EXPECT_TRUE(g.loops);
  EXPECT_EQ(g.loop_count, 0);
  ASSERT_EQ(g.frames.size(), 3u);
  EXPECT_EQ(g.frames[0].delay_cs, 4);
  EXPECT_EQ(g.frames[1].delay_cs, 3);
  EXPECT_EQ(g.frames[0].width, 48);  // the first frame is whole
  EXPECT_LT(g.frames[1].width, 48);  // later ones only the changed box
  EXPECT_EQ(g.frames[2].width * g.frames[2].height, 1);

  // Composed, frame 2 shows b: blue where b's disc is, white where a's disc was.
  auto rgb = sage::test::compose_gif(g, 2);
  auto pixel = [&](int x, int y) {
    size_t o = (size_t(y) * 48 + x) * 3;
    return Rgb{rgb[o], rgb[o + 1], rgb[o + 2]};
  };
  EXPECT_EQ(pixel(30, 20), kBlue);
  EXPECT_EQ(pixel(10, 10), kWhite);
  auto first = sage::test::compose_gif(g, 1);
  EXPECT_EQ(first[(10 * 48 + 10) * 3], kRed.r);
}

TEST(Gif, ToleranceKeepsFaintChangesAndRedrawsStrongOnes) {
  std::vector<Rgb> palette;
  for (int v = 0; v < 255; ++v) palette.push_back({uint8_t(v), uint8_t(v), uint8_t(v)});
  GifEncoder gif(20, 20, palette, 0, 12);
  gif.add_frame(Image(20, 20, {100, 100, 100}), 1);
  Image faint(20, 20, {100, 100, 100});
  fill_rect(faint, 2, 2, 5, 5, {110, 110, 110});  // within tolerance: not stored
  gif.add_frame(faint, 1);
  Image strong = faint;
  fill_rect(strong, 10, 10, 4, 3, {160, 160, 160});  // beyond it: stored exactly
  gif.add_frame(strong, 1);
  auto g = sage::test::decode_gif(gif.finish());
  ASSERT_EQ(g.error, "");
  ASSERT_EQ(g.frames.size(), 3u);
  EXPECT_EQ(g.frames[1].width * g.frames[1].height, 1);
  EXPECT_EQ(g.frames[2].x, 10);
  EXPECT_EQ(g.frames[2].width, 4);
  EXPECT_EQ(g.frames[2].height, 3);
  auto rgb = sage::test::compose_gif(g, 3);
  EXPECT_EQ(rgb[(11 * 20 + 11) * 3], 160);
  EXPECT_EQ(rgb[(3 * 20 + 3) * 3], 100);  // the faint change never shown
}

TEST(Gif, NoisyFramesRoundTripThroughTableResets) {
  // 160x120 of noise: far more than 4096 codes, so clear codes and 12-bit codes are exercised.
  std::vector<Rgb> palette;
  for (int i = 0; i < 255; ++i) palette.push_back({uint8_t(i), uint8_t(255 - i), uint8_t(i * 7)});
  GifEncoder gif(160, 120, palette);
  Image img(160, 120);
  std::mt19937 rng(7);
  for (int y = 0; y < 120; ++y)
    for (int x = 0; x < 160; ++x) img.set(x, y, palette[rng() % palette.size()]);
  gif.add_frame(img, 10);
  auto g = sage::test::decode_gif(gif.finish());
  ASSERT_EQ(g.error, "");
  ASSERT_EQ(g.frames.size(), 1u);
  auto rgb = sage::test::compose_gif(g, 1);
  EXPECT_TRUE(rgb == img.rgb());
}

TEST(Gif, ClockSpreadsDelaysToMatchTheFrameRate) {
  GifClock clock(30);  // 3.33 cs per frame
  int total = 0;
  for (int i = 0; i < 30; ++i) {
    int d = clock.next_delay_cs();
    EXPECT_TRUE(d == 3 || d == 4) << d;
    total += d;
  }
  EXPECT_EQ(total, 100);
}

TEST(Gif, RejectsMismatchedFramesAndBadPalettes) {
  EXPECT_THROW(GifEncoder(10, 10, {}), sage::Error);
  EXPECT_THROW(GifEncoder(0, 10, {kRed}), sage::Error);
  GifEncoder gif(10, 10, {kRed});
  EXPECT_THROW(gif.add_frame(Image(11, 10), 1), sage::Error);
}

TEST(FrameWriter, UnknownFormatAndMissingFfmpegFailClearly) {
  sage::test::TempDir dir;
  EXPECT_THROW(open_frame_writer(dir.file("a.avi"), 16, 16, 30, {}), sage::Error);
  if (!find_on_path("ffmpeg").empty()) GTEST_SKIP() << "ffmpeg is on PATH; its absence is not testable";
  try {
    open_frame_writer(dir.file("a.mp4"), 16, 16, 30, {});
    FAIL() << "expected an error without ffmpeg";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("ffmpeg"), std::string::npos) << e.what();
  }
}

TEST(FrameWriter, Mp4ThroughFfmpegWhenAvailable) {
  if (find_on_path("ffmpeg").empty()) GTEST_SKIP() << "ffmpeg not on PATH";
  sage::test::TempDir dir;
  std::string path = dir.file("clip.mp4");
  auto writer = open_frame_writer(path, 32, 32, 30, {});
  for (int i = 0; i < 5; ++i) writer->add_frame(pattern_image(32, 32, i));
  writer->finish();
  std::string bytes = sage::test::read_bytes(path);
  ASSERT_GT(bytes.size(), 12u);
  EXPECT_EQ(bytes.substr(4, 4), "ftyp");
}
