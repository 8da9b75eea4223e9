#pragma once
// Line plots of training curves to PNG: axes with numbered ticks (1-2-5 steps, or decades on a
// log scale), light grid, one colour per series, a legend and a title, in the built-in font.
#include <string>
#include <vector>

#include "render/raster.h"

namespace sage::render {

struct Series {
  std::string name;          // its legend entry; unnamed series have none
  std::vector<double> x, y;  // same length; non-finite y (and y <= 0 on a log axis) are gaps
};

struct PlotOptions {
  int width = 800, height = 500;
  std::string title;
  std::string x_label;  // empty: the CSV x column's name, or none
  std::string y_label;
  bool log_y = false;
};

Image plot_image(const std::vector<Series>& series, const PlotOptions& options);

// Writes the plot as PNG (atomically).
void plot_curves(const std::vector<Series>& series, const std::string& png_path,
                 const PlotOptions& options = {});

// A CSV with a header row: the x column (named, or the first column when empty) against every
// other column, or only `columns` when given. Empty and "nan" cells are gaps (validation runs
// every few steps leave most rows empty); other non-numbers fail naming line and column.
std::vector<Series> read_curves_csv(const std::string& csv_path, const std::string& x_column = "",
                                    const std::vector<std::string>& columns = {});

// read_curves_csv then plot_curves; the x label defaults to the x column's name.
void plot_curves(const std::string& csv_path, const std::string& png_path, const PlotOptions& options = {},
                 const std::vector<std::string>& columns = {});

}  // namespace sage::render
