// Training-curve plots: series drawn where their values say (linear and log axes), CSV reading
// with gaps and clear errors.
#include <gtest/gtest.h>

#include <cmath>

#include "render/plot.h"
#include "sage/error.h"
#include "test_util.h"

using namespace sage::render;

namespace {

// The first series is blue (31,119,180); its anti-aliased pixels blend it with white, and
// nothing else in a plot (grays, black text) has blue well above red.
bool first_series(Rgb c) { return c.b > c.r + 40; }

// Mean row of the first series' pixels in column x, or -1 when there are none.
double series_row(const Image& img, int x) {
  double sum = 0;
  int n = 0;
  for (int y = 0; y < img.height(); ++y)
    if (first_series(img.at(x, y))) sum += y, ++n;
  return n ? sum / n : -1;
}

// The columns where the series starts and ends.
std::pair<int, int> series_columns(const Image& img) {
  int first = -1, last = -1;
  for (int x = 0; x < img.width(); ++x)
    if (series_row(img, x) >= 0) {
      if (first < 0) first = x;
      last = x;
    }
  return {first, last};
}

Series exponential() {
  Series s{"", {}, {}};
  for (int i = 0; i <= 100; ++i) s.x.push_back(i), s.y.push_back(std::pow(10.0, -3 * i / 100.0));
  return s;
}

}  // namespace

TEST(Plot, StraightLineRisesAcrossThePlot) {
  Series s{"", {}, {}};  // unnamed: no legend to get in the way of the measurement
  for (int i = 0; i <= 50; ++i) s.x.push_back(i * 2), s.y.push_back(i * 0.1);
  PlotOptions o;
  o.width = 400;
  o.height = 300;
  o.title = "loss";
  Image img = plot_image({s}, o);
  auto [first, last] = series_columns(img);
  ASSERT_GT(first, 10);  // room for the tick labels ("0" .. "5") on the left
  ASSERT_GT(last, first + 200);
  double a = series_row(img, first + 2), b = series_row(img, (first + last) / 2),
         c = series_row(img, last - 2);
  EXPECT_GT(a, b + 50);          // rows grow downwards: rising data goes up
  EXPECT_NEAR(a - b, b - c, 4);  // linear
  EXPECT_EQ(img.at(img.width() - 2, img.height() / 2), (Rgb{255, 255, 255}));
}

TEST(Plot, LogAxisStraightensAnExponential) {
  PlotOptions o;
  o.width = 400;
  o.height = 300;
  o.log_y = true;
  Image log_img = plot_image({exponential()}, o);
  auto [first, last] = series_columns(log_img);
  ASSERT_GT(last, first + 200);
  double a = series_row(log_img, first + 3), b = series_row(log_img, (first + last) / 2),
         c = series_row(log_img, last - 3);
  EXPECT_NEAR(a - b, b - c, 4);
  EXPECT_LT(a, c);  // falling data goes down

  o.log_y = false;
  Image lin_img = plot_image({exponential()}, o);
  auto [f2, l2] = series_columns(lin_img);
  double a2 = series_row(lin_img, f2 + 3), b2 = series_row(lin_img, (f2 + l2) / 2),
         c2 = series_row(lin_img, l2 - 3);
  EXPECT_GT(std::abs((b2 - a2) - (c2 - b2)), 40);  // curved on a linear axis
}

TEST(Plot, GapsAndNonPositiveValuesOnALogAxisAreSkipped) {
  Series s{"val", {0, 1, 2, 3}, {1.0, NAN, -1.0, 0.1}};
  PlotOptions o;
  o.log_y = true;
  EXPECT_NO_THROW(plot_image({s}, o));
  EXPECT_NO_THROW(plot_image({}, o));  // "no data"
  Series bad{"bad", {0, 1}, {1}};
  EXPECT_THROW(plot_image({bad}, o), sage::Error);
}

TEST(Plot, CsvColumnsWithGapsBecomeSeries) {
  sage::test::TempDir dir;
  std::string csv = dir.file("log.csv");
  sage::test::write_bytes(csv, "step,loss,val_loss\n0,1.0,\n10,0.5,0.7\n20,0.25,\n\n30,0.125,nan\n");
  auto series = read_curves_csv(csv);
  ASSERT_EQ(series.size(), 2u);
  EXPECT_EQ(series[0].name, "loss");
  EXPECT_EQ(series[0].x, (std::vector<double>{0, 10, 20, 30}));
  EXPECT_EQ(series[0].y, (std::vector<double>{1.0, 0.5, 0.25, 0.125}));
  EXPECT_EQ(series[1].x, (std::vector<double>{10}));
  auto only = read_curves_csv(csv, "step", {"val_loss"});
  ASSERT_EQ(only.size(), 1u);
  EXPECT_EQ(only[0].name, "val_loss");

  std::string png = dir.file("log.png");
  plot_curves(csv, png);
  std::string bytes = sage::test::read_bytes(png);
  ASSERT_GT(bytes.size(), 24u);
  EXPECT_EQ(bytes.substr(1, 3), "PNG");
}

TEST(Plot, CsvErrorsNameTheLineAndColumn) {
  sage::test::TempDir dir;
  std::string csv = dir.file("bad.csv");
  sage::test::write_bytes(csv, "step,loss\n0,1.0\n1,oops\n");
  try {
    read_curves_csv(csv);
    FAIL();
  } catch (const sage::Error& e) {
    std::string m = e.what();
    EXPECT_NE(m.find("bad.csv:3"), std::string::npos) << m;
    EXPECT_NE(m.find("loss"), std::string::npos) << m;
  }
  EXPECT_THROW(read_curves_csv(csv, "epoch"), sage::Error);
  sage::test::write_bytes(csv, "");
  EXPECT_THROW(read_curves_csv(csv), sage::Error);
}
