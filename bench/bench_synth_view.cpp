// What one action step does to the synthetic world's frames, world version 1 against 2, on the
// same poses and scenes (DESIGN 6). Per action dimension, for a one-std step (the std measured
// from a generated episode) at 64 px, averaged over random poses:
//   moved:   how far the end effector's outline moves, in 64-px pixels: the Hausdorff distance
//            between its masks before and after the step, rendered at 4x (quarter-pixel steps)
//   changed: 64-px pixels whose colour changes by more than 8 levels in some channel
//   sign:    64-px pixels that differ by more than 8 levels between the +step and -step frames
//            (0: the sign of the step cannot be seen; not for the gripper, a toggle)
//   own:     the share of the step's change (its squared colour difference, all 64-px pixels)
//            that no combination of the other six dimensions' steps at the same pose explains
//            (least squares): 1 when nothing else changes the frame that way, 0 when the step
//            looks like a mix of others. A linear reader of dimension k from the change has
//            error variance noise / (own * |change|^2), so a small share hides a dimension
//            behind the others even when it moves many pixels.
// and the share of poses where the outline moves by a pixel or more.
// Usage: bench_synth_view [--poses 200] [--png view.png] [--yaw-limit 0.8] [--tilt 0.5,0.8]
// --yaw-limit L draws the poses' yaw within +-L, the range of a world with synth.yaw_limit L, as
// roll and pitch are drawn within their +-0.8 (0: the whole circle, the default). --tilt LO,HI
// draws |roll| and |pitch| within [LO, HI] instead (each sign at random): poses near the walls
// against poses near the middle.
#include <Eigen/Dense>            // the least squares of `own`
#include <opencv2/core.hpp>       // cv::Mat
#include <opencv2/imgcodecs.hpp>  // cv::imwrite
#include <opencv2/imgproc.hpp>    // cv::distanceTransform, cv::resize

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "data/rng.h"          // Rng
#include "data/synth_world.h"  // GenerateSynthEpisode, RenderSynthPose, ChangedPixels

using namespace gdlam;
using data::SynthPose;

namespace {

constexpr int kSize = 64, kFine = 4;  // the measured size, and the oversampling of the outline
const char* kDims[] = {"ee_dx", "ee_dy", "ee_dz", "ee_droll", "ee_dpitch", "ee_dyaw", "gripper"};

// Pose with action dimension k moved by `step`; the gripper has no signed step: the first step
// after a toggle takes the opening half-way (0 or 1 to 0.5), as the world does.
SynthPose Stepped(SynthPose p, int k, double step) {
  double* v[] = {&p.x, &p.y, &p.z, &p.roll, &p.pitch, &p.yaw};
  if (k == 6)
    p.opening = 0.5;
  else
    *v[k] += step;
  return p;
}

cv::Mat EeMask(const data::SynthFrame& f, int size) {
  cv::Mat m(size, size, CV_8UC1, const_cast<uint8_t*>(f.mask.data()));
  return (m & 1) != 0;
}

// sup over a in A of the distance from a to B, in pixels.
double Directed(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat dist;
  cv::distanceTransform(b == 0, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  double hi = 0;
  cv::minMaxLoc(dist, nullptr, &hi, nullptr, nullptr, a);
  return hi;
}

double Hausdorff(const cv::Mat& a, const cv::Mat& b) { return std::max(Directed(a, b), Directed(b, a)); }

struct Stats {
  double moved = 0, changed = 0, sign = 0, pixel_or_more = 0, own = 0;
};

// Column k of `changes` less its least-squares fit by the other columns, as a share of its energy.
double OwnShare(const Eigen::MatrixXd& changes, int k) {
  const double energy = changes.col(k).squaredNorm();
  if (energy == 0) return 0;  // the step changes nothing: none of it is its own
  Eigen::MatrixXd others(changes.rows(), changes.cols() - 1);
  for (int j = 0, c = 0; j < changes.cols(); ++j)
    if (j != k) others.col(c++) = changes.col(j);
  const Eigen::VectorXd fit = others.completeOrthogonalDecomposition().solve(changes.col(k));
  return (changes.col(k) - others * fit).squaredNorm() / energy;
}

}  // namespace

int main(int argc, char** argv) {
  int poses = 200;
  std::string png;
  double yaw_limit = 0, tilt_lo = 0, tilt_hi = 0.8;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--poses")) poses = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--png")) png = argv[i + 1];
    if (!std::strcmp(argv[i], "--yaw-limit")) yaw_limit = std::atof(argv[i + 1]);
    if (!std::strcmp(argv[i], "--tilt") && std::sscanf(argv[i + 1], "%lf,%lf", &tilt_lo, &tilt_hi) != 2) {
      std::fprintf(stderr, "bench_synth_view: --tilt %s: expected LO,HI (radians, e.g. 0.5,0.8)\n", argv[i + 1]);
      return 2;
    }
  }
  cv::setNumThreads(1);
  pb::SynthConfig cfg;
  cfg.set_episode_length(20000);

  // One-std steps, measured: the executed deltas of a long episode (the same in both versions).
  const auto ep = data::GenerateSynthEpisode(cfg, 16, data::SynthSplit::kId, 0);
  const size_t K = ep.factor_names.size(), T = size_t(ep.num_frames);
  std::array<double, 6> sd{};
  for (int k = 0; k < 6; ++k) {
    double m = 0, m2 = 0;
    for (size_t t = 0; t < T; ++t) m += ep.factors[t * K + size_t(k)] / double(T);
    for (size_t t = 0; t < T; ++t) m2 += std::pow(ep.factors[t * K + size_t(k)] - m, 2) / double(T);
    sd[size_t(k)] = std::sqrt(m2);
  }

  std::array<std::array<Stats, 7>, 2> stats{};  // [version - 1][dimension]
  data::Rng rng(12345);
  for (int p = 0; p < poses; ++p) {
    SynthPose pose;
    pose.x = rng.Uniform(0.3, 0.7), pose.y = rng.Uniform(0.3, 0.7), pose.z = rng.Uniform(0.2, 0.8);
    auto tilt = [&] {  // uniform in [-HI, -LO] u [LO, HI]; with LO = 0 exactly the draw of before
      const double v = rng.Uniform(-tilt_hi, tilt_hi);
      return std::copysign(tilt_lo + std::abs(v) * (1 - tilt_lo / tilt_hi), v);
    };
    pose.roll = tilt(), pose.pitch = tilt();
    pose.yaw = yaw_limit > 0 ? rng.Uniform(-yaw_limit, yaw_limit) : rng.Uniform(-3.14159, 3.14159);
    pose.opening = rng.Uniform() < 0.5 ? 1 : 0;
    for (int version = 1; version <= 2; ++version) {
      cfg.set_world_version(version);
      auto render = [&](const SynthPose& q, int size) { return data::RenderSynthPose(cfg, size, data::SynthSplit::kId, p, q); };
      const auto base = render(pose, kSize);
      const cv::Mat base_fine = EeMask(render(pose, kSize * kFine), kSize * kFine);
      Eigen::MatrixXd changes(Eigen::Index(base.rgb.size()), 7);  // per dimension, plus - base
      for (int k = 0; k < 7; ++k) {
        const double step = k < 6 ? sd[size_t(k)] : 1;
        const auto plus = render(Stepped(pose, k, step), kSize), minus = render(Stepped(pose, k, -step), kSize);
        const double moved = Hausdorff(base_fine, EeMask(render(Stepped(pose, k, step), kSize * kFine), kSize * kFine)) / kFine;
        Stats& s = stats[size_t(version - 1)][size_t(k)];
        s.moved += moved / poses;
        s.changed += double(data::ChangedPixels(base, plus, 8)) / poses;
        if (k < 6) s.sign += double(data::ChangedPixels(plus, minus, 8)) / poses;
        s.pixel_or_more += (moved >= 1 ? 1.0 : 0.0) / poses;
        for (size_t i = 0; i < base.rgb.size(); ++i)
          changes(Eigen::Index(i), k) = double(plus.rgb[i]) - double(base.rgb[i]);
      }
      for (int k = 0; k < 7; ++k) stats[size_t(version - 1)][size_t(k)].own += OwnShare(changes, k) / poses;
    }
  }

  std::printf("one-std action steps at %d px, %d poses (moved: outline displacement in px; changed, sign: pixels)\n",
              kSize, poses);
  std::printf("%-10s %9s | %8s %7s %7s %6s %5s | %8s %7s %7s %6s %5s\n", "dimension", "step", "v1 moved", "changed",
              "sign", ">=1px", "own", "v2 moved", "changed", "sign", ">=1px", "own");
  for (int k = 0; k < 7; ++k) {
    const Stats &a = stats[0][size_t(k)], &b = stats[1][size_t(k)];
    const std::string step = k < 6 ? std::to_string(sd[size_t(k)]).substr(0, 7) : "toggle";
    std::printf("%-10s %9s | %8.2f %7.1f %7.1f %5.0f%% %5.2f | %8.2f %7.1f %7.1f %5.0f%% %5.2f\n", kDims[k], step.c_str(),
                a.moved, a.changed, a.sign, 100 * a.pixel_or_more, a.own, b.moved, b.changed, b.sign, 100 * b.pixel_or_more,
                b.own);
  }

  // A picture of the same: per dimension, v1 at -3, 0, +3 steps, then v2, each 64 px shown x3.
  if (!png.empty()) {
    const SynthPose pose{0.5, 0.45, 0.5, 0.3, -0.3, 0.6, 1};
    cv::Mat sheet(7 * kSize * 3, 6 * kSize * 3, CV_8UC3);
    for (int k = 0; k < 7; ++k)
      for (int version = 1; version <= 2; ++version)
        for (int j = -1; j <= 1; ++j) {
          cfg.set_world_version(version);
          const double step = k < 6 ? 3 * sd[size_t(k)] * j : j;
          const SynthPose q = j == 0 ? pose : k < 6 ? Stepped(pose, k, step) : SynthPose{pose.x, pose.y, pose.z, pose.roll,
                                                                                         pose.pitch, pose.yaw, j > 0 ? 0.0 : 0.5};
          auto f = data::RenderSynthPose(cfg, kSize, data::SynthSplit::kId, 0, q);
          cv::Mat rgb(kSize, kSize, CV_8UC3, f.rgb.data()), big, bgr;
          cv::resize(rgb, big, {kSize * 3, kSize * 3}, 0, 0, cv::INTER_NEAREST);
          cv::cvtColor(big, bgr, cv::COLOR_RGB2BGR);
          bgr.copyTo(sheet(cv::Rect(((version - 1) * 3 + j + 1) * kSize * 3, k * kSize * 3, kSize * 3, kSize * 3)));
        }
    cv::imwrite(png, sheet);
    std::printf("wrote %s: rows %s .. %s; columns v1 at -3, 0, +3 steps, then v2\n", png.c_str(), kDims[0], kDims[6]);
  }
  return 0;
}
