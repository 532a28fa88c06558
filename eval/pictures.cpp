#include "eval/pictures.h"

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "common/atomic_file.h"  // AtomicFile
#include "common/error.h"        // GDLAM_CHECK

namespace gdlam::eval {

namespace {

const cv::Scalar kBlack(0, 0, 0), kWhite(255, 255, 255), kGrey(200, 200, 200);
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;

void Save(const std::string& path, const cv::Mat& img) {
  AtomicFile file(path);
  std::vector<uchar> png;
  // zlib's level 9: reports are committed (docs/study*), and OpenCV's default writes 2.4 times the bytes.
  GDLAM_CHECK(cv::imencode(".png", img, png, {cv::IMWRITE_PNG_COMPRESSION, 9}), "{}: PNG encoding failed", path);
  {
    std::ofstream out(file.temp_path(), std::ios::binary);
    out.write(reinterpret_cast<const char*>(png.data()), std::streamsize(png.size()));
    GDLAM_CHECK(out.good(), "{}: write failed (disk full?)", path);
  }
  file.Commit();
}

void Text(cv::Mat& img, const std::string& s, cv::Point at, double scale = 0.45, cv::Scalar color = kBlack,
          bool centred = false) {
  int base = 0;
  const auto size = cv::getTextSize(s, kFont, scale, 1, &base);
  if (centred) at.x -= size.width / 2;
  cv::putText(img, s, at, kFont, scale, color, 1, cv::LINE_AA);
}

// Viridis-like colour of v in [0, 1] through OpenCV's colormap (BGR).
cv::Vec3b Colour(double v) {
  cv::Mat one(1, 1, CV_8UC1, cv::Scalar(std::clamp(v, 0.0, 1.0) * 255));
  cv::Mat c;
  cv::applyColorMap(one, c, cv::COLORMAP_VIRIDIS);
  return c.at<cv::Vec3b>(0, 0);
}

// Ten distinguishable line colours (BGR), cycled.
cv::Scalar LineColour(size_t i) {
  static const cv::Scalar kPalette[] = {{180, 119, 31}, {14, 127, 255}, {44, 160, 44},  {40, 39, 214},   {189, 103, 148},
                                        {75, 86, 140},  {194, 119, 227}, {127, 127, 127}, {34, 189, 188}, {207, 190, 23}};
  return kPalette[i % 10];
}

std::string Fmt(double v) {
  char b[32];
  std::snprintf(b, sizeof b, std::fabs(v) >= 100 || (v != 0 && std::fabs(v) < 0.01) ? "%.2g" : "%.2f", v);
  return b;
}

}  // namespace

void WriteMatrixHeatmap(const std::string& path, const std::string& title, const std::vector<double>& m, int n,
                        const std::string& row_label, const std::string& col_label) {
  const int cell = 72, left = 90, top = 70;
  cv::Mat img(top + n * cell + 50, left + n * cell + 90, CV_8UC3, kWhite);
  Text(img, title, {10, 22}, 0.55);
  const double hi = std::max(1e-12, *std::max_element(m.begin(), m.end()));
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      const double v = m[size_t(i * n + j)];
      const auto c = Colour(v / hi);
      const cv::Rect r(left + j * cell, top + i * cell, cell, cell);
      cv::rectangle(img, r, cv::Scalar(c[0], c[1], c[2]), cv::FILLED);
      const bool dark = (0.299 * c[2] + 0.587 * c[1] + 0.114 * c[0]) < 128;
      Text(img, Fmt(v), {r.x + cell / 2, r.y + cell / 2 + 5}, 0.45, dark ? kWhite : kBlack, true);
    }
    Text(img, "g" + std::to_string(i), {left - 30, top + i * cell + cell / 2 + 5});
    Text(img, "g" + std::to_string(i), {left + i * cell + cell / 2, top - 8}, 0.45, kBlack, true);
  }
  Text(img, col_label, {left + n * cell / 2, top - 28}, 0.45, kBlack, true);
  Text(img, row_label, {8, top + n * cell + 30}, 0.45);
  // Colour bar 0 .. max.
  const int bx = left + n * cell + 20, bh = n * cell;
  for (int y = 0; y < bh; ++y) {
    const auto c = Colour(1.0 - double(y) / std::max(1, bh - 1));
    cv::line(img, {bx, top + y}, {bx + 16, top + y}, cv::Scalar(c[0], c[1], c[2]));
  }
  Text(img, Fmt(hi), {bx, top - 6}, 0.4);
  Text(img, "0", {bx, top + bh + 14}, 0.4);
  Save(path, img);
}

void WriteGateGrid(const std::string& path, const std::string& title, const std::vector<std::vector<GateCell>>& cells,
                   const std::vector<std::string>& row_names, const std::vector<std::string>& col_names) {
  const int cell = 128, left = 70, top = 56;
  const int rows = int(cells.size()), cols = rows ? int(cells[0].size()) : 0;
  // Colours run from 0 to the largest gate in the picture, so that the shape of nearly shut gates
  // (0.02, or 1e-5 under the paper's L_ge) is visible; the caption gives that largest value.
  float hi = 0;
  for (const auto& row : cells)
    for (const auto& g : row)
      for (float v : g.gate) hi = std::max(hi, v);
  if (!(hi > 0)) hi = 1;
  cv::Mat img(top + rows * cell + 30, std::max(left + cols * cell + 10, 420), CV_8UC3, kWhite);
  Text(img, title, {10, 22}, 0.55);
  for (int c = 0; c < cols; ++c) Text(img, col_names[size_t(c)], {left + c * cell + cell / 2, top - 8}, 0.4, kBlack, true);
  for (int r = 0; r < rows; ++r) {
    Text(img, row_names[size_t(r)], {6, top + r * cell + cell / 2 + 5});
    for (int c = 0; c < cols; ++c) {
      const GateCell& g = cells[size_t(r)][size_t(c)];
      cv::Mat base(cell, cell, CV_8UC3, kGrey);
      if (!g.rgb.empty()) {
        cv::Mat rgb(g.height, g.width, CV_8UC3, const_cast<uint8_t*>(g.rgb.data())), bgr;
        cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
        cv::resize(bgr, base, {cell, cell}, 0, 0, cv::INTER_AREA);
      }
      cv::Mat gate(g.grid, g.grid, CV_32FC1, const_cast<float*>(g.gate.data())), up, heat;
      cv::resize(gate, up, {cell, cell}, 0, 0, cv::INTER_NEAREST);
      up.convertTo(up, CV_8UC1, 255.0 / double(hi));
      cv::applyColorMap(up, heat, cv::COLORMAP_JET);
      cv::Mat blend;
      cv::addWeighted(base, 0.45, heat, 0.55, 0, blend);
      blend.copyTo(img(cv::Rect(left + c * cell, top + r * cell, cell, cell)));
      cv::rectangle(img, cv::Rect(left + c * cell, top + r * cell, cell, cell), kWhite);
    }
  }
  Text(img, "gate 0 (blue) .. " + Fmt(hi) + " (red, the largest gate here) over the frame", {10, top + rows * cell + 20}, 0.4);
  Save(path, img);
}

void WriteLinePlot(const std::string& path, const std::string& title, const std::string& x_label,
                   const std::string& y_label, const std::vector<Series>& series, bool log_y,
                   const std::vector<std::string>& x_tick_names) {
  const int W = 760, H = 440, left = 80, right = 190, top = 40, bottom = 60;
  cv::Mat img(H, W, CV_8UC3, kWhite);
  Text(img, title, {10, 22}, 0.55);
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  auto ty = [&](double y) { return log_y ? std::log10(std::max(y, 1e-12)) : y; };
  for (const auto& s : series)
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!std::isfinite(s.y[i])) continue;
      x0 = std::min(x0, s.x[i]), x1 = std::max(x1, s.x[i]);
      y0 = std::min(y0, ty(s.y[i])), y1 = std::max(y1, ty(s.y[i]));
    }
  if (x0 > x1) x0 = 0, x1 = 1, y0 = 0, y1 = 1;
  if (x1 - x0 < 1e-12) x0 -= 0.5, x1 += 0.5;
  if (y1 - y0 < 1e-12) y0 -= 0.5, y1 += 0.5;
  const double pad = 0.05 * (y1 - y0);
  y0 -= pad, y1 += pad;
  const int pw = W - left - right, ph = H - top - bottom;
  auto px = [&](double x) { return int(left + (x - x0) / (x1 - x0) * pw); };
  auto py = [&](double y) { return int(top + ph - (ty(y) - y0) / (y1 - y0) * ph); };
  cv::rectangle(img, cv::Rect(left, top, pw, ph), kBlack);
  for (int k = 0; k <= 4; ++k) {  // y ticks
    const double v = y0 + (y1 - y0) * k / 4;
    const int y = int(top + ph - double(k) / 4 * ph);
    cv::line(img, {left - 4, y}, {left, y}, kBlack);
    Text(img, Fmt(log_y ? std::pow(10.0, v) : v), {6, y + 4}, 0.4);
  }
  if (!x_tick_names.empty()) {
    for (size_t k = 0; k < x_tick_names.size(); ++k) Text(img, x_tick_names[k], {px(double(k)), top + ph + 18}, 0.45, kBlack, true);
  } else {
    for (int k = 0; k <= 4; ++k) {
      const double v = x0 + (x1 - x0) * k / 4;
      Text(img, Fmt(v), {px(v), top + ph + 18}, 0.4, kBlack, true);
    }
  }
  Text(img, x_label, {left + pw / 2, H - 14}, 0.45, kBlack, true);
  Text(img, y_label + (log_y ? " (log scale)" : ""), {left + 60, top - 8}, 0.45);
  for (size_t s = 0; s < series.size(); ++s) {
    const cv::Scalar colour = LineColour(s);
    std::vector<cv::Point> pts;
    for (size_t i = 0; i < series[s].x.size(); ++i)
      if (std::isfinite(series[s].y[i])) pts.emplace_back(px(series[s].x[i]), py(series[s].y[i]));
    if (pts.size() > 1) cv::polylines(img, pts, false, colour, 2, cv::LINE_AA);
    if (pts.size() <= 8)
      for (const auto& p : pts) cv::circle(img, p, 4, colour, cv::FILLED, cv::LINE_AA);
    const int ly = top + 14 + int(s) * 18;
    cv::line(img, {W - right + 10, ly - 4}, {W - right + 30, ly - 4}, colour, 2);
    Text(img, series[s].name, {W - right + 36, ly}, 0.4);
  }
  Save(path, img);
}

bool WriteLossCurves(const std::string& path, const std::string& metrics_jsonl) {
  std::ifstream in(metrics_jsonl);
  if (!in) return false;
  std::map<std::string, Series> by_key;
  std::string line;
  while (std::getline(in, line)) {
    const auto j = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
    if (!j.is_object() || !j.contains("step")) continue;  // a torn last line of a killed run
    for (const auto& [k, v] : j.items()) {
      if (k.rfind("loss/", 0) != 0 || k.find("kl_group") != std::string::npos || !v.is_number()) continue;
      auto& s = by_key[k];
      s.name = k.substr(5);
      s.x.push_back(j["step"].get<double>());
      s.y.push_back(v.get<double>());
    }
  }
  std::vector<Series> series;
  for (auto& [k, s] : by_key)
    if (!s.y.empty() && *std::max_element(s.y.begin(), s.y.end()) > 0) series.push_back(std::move(s));
  if (series.empty()) return false;
  WriteLinePlot(path, "loss terms (" + std::filesystem::path(metrics_jsonl).parent_path().filename().string() + ")",
                "step", "value", series, /*log_y=*/true);
  return true;
}

}  // namespace gdlam::eval
