// The report's pictures (DESIGN 8), PNG via OpenCV, each readable without the report: its title,
// axes and values are drawn into it. Writes are atomic (a failed write leaves no file).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace gdlam::eval {

/// An annotated heatmap of an n x n matrix (the paper's Figure 1a response matrix): rows are the
/// responding groups, columns the intervened ones; every cell shows its value.
void WriteMatrixHeatmap(const std::string& path, const std::string& title, const std::vector<double>& m, int n,
                        const std::string& row_label, const std::string& col_label);

/// One cell of a gate grid: an RGB frame (may be empty: a grey background) and a gate map on the
/// token grid (grid x grid values in [0, 1]), blended as a heat overlay.
struct GateCell {
  std::vector<uint8_t> rgb;  // [H, W, 3] or empty
  int height = 0, width = 0;
  std::vector<float> gate;   // [grid * grid]
  int grid = 0;
};

/// Rows = groups, columns = frames or checkpoints (Figure "Spatial gate maps").
void WriteGateGrid(const std::string& path, const std::string& title, const std::vector<std::vector<GateCell>>& cells,
                   const std::vector<std::string>& row_names, const std::vector<std::string>& col_names);

/// One line of a plot.
struct Series {
  std::string name;
  std::vector<double> x, y;
};

/// A line plot with axes, ticks and a legend; log_y for loss curves spanning decades.
void WriteLinePlot(const std::string& path, const std::string& title, const std::string& x_label,
                   const std::string& y_label, const std::vector<Series>& series, bool log_y = false,
                   const std::vector<std::string>& x_tick_names = {});

/// Loss curves of a run's metrics.jsonl (every "loss/..." key except per-group KL); returns false
/// (and writes nothing) when the file is missing or holds no records.
bool WriteLossCurves(const std::string& path, const std::string& metrics_jsonl);

}  // namespace gdlam::eval
