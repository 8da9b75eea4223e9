#include "render/plot.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include "core/files.h"
#include "render/codecs.h"
#include "sage/error.h"

namespace sage::render {

namespace {

const Rgb kAxis{60, 60, 60}, kGrid{225, 225, 225}, kText{40, 40, 40};
const Rgb kSeriesColours[] = {{31, 119, 180},  {255, 127, 14}, {44, 160, 44},   {214, 39, 40},
                              {148, 103, 189}, {140, 86, 75},  {227, 119, 194}, {127, 127, 127},
                              {188, 189, 34},  {23, 190, 207}};

struct Axis {
  double lo = 0, hi = 1;
  bool log = false;
  double value_of(double v) const { return log ? std::log10(v) : v; }
  // Fraction of the way from lo to hi.
  double fraction(double v) const { return (value_of(v) - lo) / (hi - lo); }
};

double nice_step(double range, int target_ticks) {
  double raw = range / std::max(1, target_ticks);
  double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (m * magnitude >= raw) return m * magnitude;
  return 10 * magnitude;
}

// Axis range from the data, padded; a linear axis snaps outwards to its tick step.
Axis make_axis(double lo, double hi, bool log, bool pad) {
  Axis a;
  a.log = log;
  if (log) lo = std::log10(lo), hi = std::log10(hi);
  if (!(hi > lo)) {
    double half = std::abs(lo) > 0 ? std::abs(lo) * 0.1 : 1.0;
    lo -= half, hi += half;
  }
  if (pad) {
    double margin = 0.04 * (hi - lo);
    lo -= margin, hi += margin;
  }
  a.lo = lo, a.hi = hi;
  return a;
}

struct Tick {
  double value;  // in data units
  std::string label;
};

std::string format_number(double v, double step) {
  char buf[32];
  double a = std::abs(v);
  if (a < step * 1e-6) return "0";
  if (a >= 1e6 && step >= 1e5) {
    std::snprintf(buf, sizeof buf, "%gM", v / 1e6);
  } else if (a >= 1e4 && step >= 1e3) {
    std::snprintf(buf, sizeof buf, "%gk", v / 1e3);
  } else if (a < 1e-3 || step < 1e-4) {
    std::snprintf(buf, sizeof buf, "%.2g", v);
  } else {
    int decimals = std::max(0, int(-std::floor(std::log10(step) + 1e-9)));
    std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  }
  return buf;
}

std::vector<Tick> linear_ticks(const Axis& a, int target) {
  double step = nice_step(a.hi - a.lo, target);
  std::vector<Tick> ticks;
  for (double v = std::ceil(a.lo / step - 1e-9) * step; v <= a.hi + 1e-9 * step; v += step)
    ticks.push_back({v, format_number(v, step)});
  return ticks;
}

std::string decade_label(int e) {
  if (e >= -2 && e <= 3) return format_number(std::pow(10.0, e), std::pow(10.0, e));
  return "1e" + std::to_string(e);
}

// Decades; within less than two decades also 2x and 5x.
std::vector<Tick> log_ticks(const Axis& a) {
  std::vector<Tick> ticks;
  const bool fine = a.hi - a.lo < 2;
  for (int e = int(std::floor(a.lo)); e <= int(std::ceil(a.hi)); ++e)
    for (double m : {1.0, 2.0, 5.0}) {
      if (m != 1 && !fine) continue;
      double v = m * std::pow(10.0, e), lv = std::log10(v);
      if (lv < a.lo - 1e-9 || lv > a.hi + 1e-9) continue;
      ticks.push_back({v, m == 1 ? decade_label(e) : format_number(v, v)});
    }
  return ticks;
}

bool usable(double x, double y, bool log_y) {
  return std::isfinite(x) && std::isfinite(y) && (!log_y || y > 0);
}

}  // namespace

Image plot_image(const std::vector<Series>& series, const PlotOptions& o) {
  if (o.width < 200 || o.height < 150 || o.width > 8192 || o.height > 8192)
    fail("plot", "image size " + std::to_string(o.width) + "x" + std::to_string(o.height) +
                     " outside 200x150..8192x8192");
  double xlo = 1e300, xhi = -1e300, ylo = 1e300, yhi = -1e300;
  for (const auto& s : series) {
    if (s.x.size() != s.y.size())
      fail("plot", "series '" + s.name + "' has " + std::to_string(s.x.size()) + " x values and " +
                       std::to_string(s.y.size()) + " y values");
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!usable(s.x[i], s.y[i], o.log_y)) continue;
      xlo = std::min(xlo, s.x[i]), xhi = std::max(xhi, s.x[i]);
      ylo = std::min(ylo, s.y[i]), yhi = std::max(yhi, s.y[i]);
    }
  }
  const bool has_data = xhi >= xlo;
  if (!has_data) xlo = 0, xhi = 1, ylo = o.log_y ? 1 : 0, yhi = o.log_y ? 10 : 1;
  Axis ax = make_axis(xlo, xhi, false, false), ay = make_axis(ylo, yhi, o.log_y, true);

  const int s = o.height >= 400 ? 2 : 1;
  const int th = text_height(s);
  auto yticks = o.log_y ? log_ticks(ay) : linear_ticks(ay, 6);
  auto xticks = linear_ticks(ax, 6);
  int ylabel_width = 0;
  for (const auto& t : yticks) ylabel_width = std::max(ylabel_width, text_width(t.label, s));

  // The plot area inside margins for title, tick labels and axis labels.
  const int left = 10 * s + ylabel_width + (o.y_label.empty() ? 0 : th + 6 * s);
  const int right = o.width - 12 * s;
  const int top = o.title.empty() ? 10 * s : th + 14 * s;
  const int bottom = o.height - (th + 12 * s) - (o.x_label.empty() ? 0 : th + 6 * s);
  auto px = [&](double x) { return left + ax.fraction(x) * (right - left); };
  auto py = [&](double y) { return bottom - ay.fraction(y) * (bottom - top); };

  Image img(o.width, o.height, {255, 255, 255});
  for (const auto& t : yticks) {
    double y = py(t.value);
    draw_line(img, left, y, right, y, 1, kGrid);
    draw_line(img, left - 4 * s, y, left, y, 1, kAxis);
    draw_text(img, left - 6 * s - text_width(t.label, s), int(std::lround(y)) - th / 2, t.label, kText, s);
  }
  for (const auto& t : xticks) {
    double x = px(t.value);
    draw_line(img, x, top, x, bottom, 1, kGrid);
    draw_line(img, x, bottom, x, bottom + 4 * s, 1, kAxis);
    draw_text(img, int(std::lround(x)) - text_width(t.label, s) / 2, bottom + 6 * s, t.label, kText, s);
  }
  draw_line(img, left, top, left, bottom, 1.5, kAxis);
  draw_line(img, left, bottom, right, bottom, 1.5, kAxis);
  if (!o.title.empty()) draw_text(img, (o.width - text_width(o.title, s)) / 2, 6 * s, o.title, kText, s);
  if (!o.x_label.empty())
    draw_text(img, (left + right - text_width(o.x_label, s)) / 2, o.height - th - 4 * s, o.x_label, kText, s);
  if (!o.y_label.empty()) {
    // Vertical text: each character on its own line, centred on the axis.
    int total = int(o.y_label.size()) * (th + s);
    for (size_t i = 0; i < o.y_label.size(); ++i)
      draw_text(img, 4 * s, (top + bottom - total) / 2 + int(i) * (th + s), std::string(1, o.y_label[i]),
                kText, s);
  }

  for (size_t k = 0; k < series.size(); ++k) {
    const auto& sr = series[k];
    Rgb c = kSeriesColours[k % 10];
    size_t points = 0;
    for (size_t i = 0; i < sr.x.size(); ++i) points += usable(sr.x[i], sr.y[i], o.log_y);
    bool have_prev = false;
    double x0 = 0, y0 = 0;
    for (size_t i = 0; i < sr.x.size(); ++i) {
      if (!usable(sr.x[i], sr.y[i], o.log_y)) {
        have_prev = false;  // a gap breaks the line
        continue;
      }
      double x = px(sr.x[i]), y = py(sr.y[i]);
      if (have_prev) draw_line(img, x0, y0, x, y, 1.5 * s, c);
      if (points <= 40) fill_disc(img, x, y, 2.5 * s, c);
      x0 = x, y0 = y, have_prev = true;
    }
  }

  // Legend inside the plot area, in the corner that hides the fewest points; unnamed series
  // are left out of it.
  std::vector<size_t> named;
  for (size_t k = 0; k < series.size(); ++k)
    if (!series[k].name.empty()) named.push_back(k);
  if (!named.empty()) {
    int w = 0;
    for (size_t k : named) w = std::max(w, text_width(series[k].name, s));
    const int pad = 5 * s, line = th + 4 * s, swatch = 14 * s;
    w += swatch + 3 * pad;
    int h = int(named.size()) * line + 2 * pad - 4 * s;
    int x0 = right - w - 6 * s, y0 = top + 6 * s;
    long fewest = -1;
    for (int corner = 0; corner < 4; ++corner) {
      int cx = corner % 2 == 0 ? right - w - 6 * s : left + 6 * s;
      int cy = corner < 2 ? top + 6 * s : bottom - h - 6 * s;
      long hidden = 0;
      for (const auto& sr : series)
        for (size_t i = 0; i < sr.x.size(); ++i) {
          if (!usable(sr.x[i], sr.y[i], o.log_y)) continue;
          double x = px(sr.x[i]), y = py(sr.y[i]);
          hidden += x >= cx && x <= cx + w && y >= cy && y <= cy + h;
        }
      if (fewest < 0 || hidden < fewest) fewest = hidden, x0 = cx, y0 = cy;
    }
    fill_rect(img, x0, y0, w, h, {255, 255, 255}, 0.85);
    for (size_t row = 0; row < named.size(); ++row) {
      size_t k = named[row];
      int y = y0 + pad + int(row) * line;
      draw_line(img, x0 + pad, y + th / 2.0, x0 + pad + swatch, y + th / 2.0, 2 * s, kSeriesColours[k % 10]);
      draw_text(img, x0 + 2 * pad + swatch, y, series[k].name, kText, s);
    }
  }
  if (!has_data) {
    const std::string msg = "no data";
    draw_text(img, (left + right - text_width(msg, s)) / 2, (top + bottom) / 2, msg, kText, s);
  }
  return img;
}

void plot_curves(const std::vector<Series>& series, const std::string& png_path, const PlotOptions& options) {
  write_png(png_path, plot_image(series, options));
}

namespace {

std::vector<std::string> split_csv_line(const std::string& line) {
  std::vector<std::string> cells;
  std::string cell;
  std::stringstream ss(line);
  while (std::getline(ss, cell, ',')) {
    size_t a = cell.find_first_not_of(" \t\r"), b = cell.find_last_not_of(" \t\r");
    cells.push_back(a == std::string::npos ? "" : cell.substr(a, b - a + 1));
  }
  if (!line.empty() && line.back() == ',') cells.push_back("");
  return cells;
}

struct CsvCurves {
  std::string x_name;
  std::vector<Series> series;
};

CsvCurves load_csv(const std::string& csv_path, const std::string& x_column,
                   const std::vector<std::string>& columns) {
  std::stringstream in(read_file(csv_path));
  std::string line;
  if (!std::getline(in, line)) fail(csv_path, "empty file, expected a header row");
  auto header = split_csv_line(line);
  if (header.size() < 2) fail(csv_path + ":1", "expected a header with an x column and a curve");
  auto find = [&](const std::string& name) -> int {
    for (size_t i = 0; i < header.size(); ++i)
      if (header[i] == name) return int(i);
    fail(csv_path + ":1", "no column '" + name + "' in the header");
  };
  const int xi = x_column.empty() ? 0 : find(x_column);
  std::vector<int> yi;
  if (columns.empty()) {
    for (int i = 0; i < int(header.size()); ++i)
      if (i != xi) yi.push_back(i);
  } else {
    for (const auto& c : columns) yi.push_back(find(c));
  }
  std::vector<Series> series;
  for (int i : yi) series.push_back({header[i], {}, {}});

  auto parse = [&](const std::string& cell, int line_no, int col, double& out) {
    if (cell.empty() || cell == "nan" || cell == "NaN") return false;
    char* end = nullptr;
    out = std::strtod(cell.c_str(), &end);
    if (end == cell.c_str() || *end != '\0')
      fail(csv_path + ":" + std::to_string(line_no),
           "column '" + header[col] + "': expected a number, got '" + cell + "'");
    return true;
  };
  int line_no = 1;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    auto cells = split_csv_line(line);
    if (cells.size() > header.size())
      fail(csv_path + ":" + std::to_string(line_no), "expected at most " + std::to_string(header.size()) +
                                                         " cells, got " + std::to_string(cells.size()));
    double x;
    if (xi >= int(cells.size()) || !parse(cells[xi], line_no, xi, x)) continue;
    for (size_t k = 0; k < yi.size(); ++k) {
      double y;
      if (yi[k] < int(cells.size()) && parse(cells[yi[k]], line_no, yi[k], y)) {
        series[k].x.push_back(x);
        series[k].y.push_back(y);
      }
    }
  }
  return {header[xi], series};
}

}  // namespace

std::vector<Series> read_curves_csv(const std::string& csv_path, const std::string& x_column,
                                    const std::vector<std::string>& columns) {
  return load_csv(csv_path, x_column, columns).series;
}

void plot_curves(const std::string& csv_path, const std::string& png_path, const PlotOptions& options,
                 const std::vector<std::string>& columns) {
  auto curves = load_csv(csv_path, "", columns);
  PlotOptions o = options;
  if (o.x_label.empty()) o.x_label = curves.x_name;
  plot_curves(curves.series, png_path, o);
}

}  // namespace sage::render
