#include "data/synth_world.h"

#include <opencv2/core.hpp>     // cv::Mat
#include <opencv2/imgproc.hpp>  // cv::fillConvexPoly, cv::warpAffine, cv::circle, cv::line
#include <opencv2/videoio.hpp>  // cv::VideoWriter

#include <array>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "common/atomic_file.h"   // AtomicFile, WriteFileAtomic
#include "common/error.h"         // GDLAM_ASSERT, GDLAM_CHECK
#include "data/dataset_writer.h"  // DatasetWriter
#include "data/rng.h"             // Rng

namespace gdlam::data {

const std::vector<std::string>& SynthFactorNames() {
  static const std::vector<std::string> names = {
      "ee_dx",    "ee_dy",         "ee_dz",         "ee_droll", "ee_dpitch", "ee_dyaw", "gripper", "object_dx",
      "object_dy", "pan_dx",       "pan_dy",        "distractor_dx", "distractor_dy", "light_d", "hue_d"};
  return names;
}

const std::vector<std::string>& SynthMaskNames() {
  static const std::vector<std::string> names = {"end_effector", "object", "distractor", "background"};
  return names;
}

namespace {

constexpr double kPi = 3.141592653589793;
enum Cause : uint64_t { kEe = 1, kEeRot, kGripper, kObject, kPan, kDistractor, kAppearance, kLayout };
enum MaskBit : uint8_t { kMaskEe = 1, kMaskObject = 2, kMaskDistractor = 4, kMaskBackground = 8 };

// A smooth random velocity: Ornstein-Uhlenbeck with correlation time `tau` steps and stationary
// standard deviation `sigma`. One per cause dimension, each on its cause's own stream.
struct Ou {
  double v = 0, rho = 0, sigma = 0;
  Ou(double tau, double s) : rho(std::exp(-1.0 / tau)), sigma(s) {}
  double Step(Rng& rng) {
    v = rho * v + std::sqrt(1 - rho * rho) * sigma * rng.Normal();
    return v;
  }
};

// Moves x by v inside [lo, hi], reflecting the velocity at a wall. Returns the executed delta.
double Bounded(double* x, Ou* ou, double lo, double hi) {
  double dx = ou->v;
  if (*x + dx < lo || *x + dx > hi) {
    ou->v = -ou->v;
    dx = -dx;
  }
  if (*x + dx < lo || *x + dx > hi) dx = 0;  // step larger than the box
  *x += dx;
  return dx;
}

// Per-split look: textures, colours and layout change in the OOD split, the causes do not.
struct Style {
  cv::Scalar table_a, table_b, object, arm, gripper, distractor;
  bool stripes;          // table pattern: stripes (OOD) or checker (ID)
  bool round_object;     // object shape
  double object_lo, object_hi;  // object start region
};

Style MakeStyle(SynthSplit split, Rng& rng) {
  auto jitter = [&](double r, double g, double b) {
    return cv::Scalar(std::clamp(r + rng.Uniform(-20, 20), 0.0, 255.0), std::clamp(g + rng.Uniform(-20, 20), 0.0, 255.0),
                      std::clamp(b + rng.Uniform(-20, 20), 0.0, 255.0));
  };
  Style s;
  if (split == SynthSplit::kId) {
    s.table_a = jitter(150, 110, 70);
    s.table_b = jitter(170, 130, 90);
    s.object = jitter(200, 40, 40);
    s.arm = jitter(90, 90, 100);
    s.gripper = jitter(230, 230, 235);
    s.distractor = jitter(40, 160, 220);
    s.stripes = false;
    s.round_object = false;
    s.object_lo = 0.3;
    s.object_hi = 0.7;
  } else {
    s.table_a = jitter(70, 110, 80);
    s.table_b = jitter(110, 150, 120);
    s.object = jitter(240, 200, 30);
    s.arm = jitter(150, 60, 140);
    s.gripper = jitter(30, 30, 30);
    s.distractor = jitter(230, 120, 200);
    s.stripes = true;
    s.round_object = true;
    s.object_lo = 0.2;
    s.object_hi = 0.8;
  }
  return s;
}

// The table texture on a canvas larger than the frame, so a pan shows more table, not a border.
cv::Mat MakeTable(const Style& st, int size, Rng& rng) {
  const int big = size * 3 / 2;
  cv::Mat table(big, big, CV_8UC3, st.table_a);
  const int cell = std::max(2, size / 8);
  for (int y = 0; y < big; ++y) {
    auto* row = table.ptr<cv::Vec3b>(y);
    for (int x = 0; x < big; ++x) {
      const bool b = st.stripes ? ((x + y / 2) / cell) % 2 == 0 : ((x / cell) + (y / cell)) % 2 == 0;
      const cv::Scalar& c = b ? st.table_b : st.table_a;
      const double n = rng.Uniform(-8, 8);  // fixed grain, part of the texture
      for (int k = 0; k < 3; ++k) row[x][k] = cv::saturate_cast<uint8_t>(c[k] + n);
    }
  }
  return table;
}

struct World {
  // End effector: position in frame units, depth z in [0, 1], roll/pitch/yaw in radians.
  double x, y, z, roll, pitch, yaw;
  double opening, gripper_cmd;
  double ox, oy, pan_x = 0, pan_y = 0, dx_, dy_, light = 1, hue = 0;
};

constexpr int kShift = 4;  // sub-pixel bits for OpenCV drawing
cv::Point Px(double x, double y, int size) {
  return cv::Point(int(std::lround(x * size * (1 << kShift))), int(std::lround(y * size * (1 << kShift))));
}

void DrawScene(const World& w, const Style& st, const cv::Mat& table, int size, double obj_half, cv::Mat* rgb,
               cv::Mat* label) {
  // Camera/base pan: the table and everything on it shift together.
  const double off = (table.cols - size) / 2.0;
  cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, -(off - w.pan_x * size), 0, 1, -(off - w.pan_y * size));
  cv::warpAffine(table, *rgb, m, cv::Size(size, size), cv::INTER_LINEAR, cv::BORDER_REFLECT);
  label->setTo(0);
  const double px = w.pan_x, py = w.pan_y;

  // Object (drawn first: the arm passes over it).
  const double ox = w.ox + px, oy = w.oy + py;
  if (st.round_object) {
    cv::circle(*rgb, Px(ox, oy, size), int(obj_half * size * (1 << kShift)), st.object, cv::FILLED, cv::LINE_AA, kShift);
    cv::circle(*label, Px(ox, oy, size), int(obj_half * size * (1 << kShift)), kMaskObject, cv::FILLED, cv::LINE_8, kShift);
  } else {
    std::array<cv::Point, 4> q = {Px(ox - obj_half, oy - obj_half, size), Px(ox + obj_half, oy - obj_half, size),
                                  Px(ox + obj_half, oy + obj_half, size), Px(ox - obj_half, oy + obj_half, size)};
    cv::fillConvexPoly(*rgb, q.data(), 4, st.object, cv::LINE_AA, kShift);
    cv::fillConvexPoly(*label, q.data(), 4, kMaskObject, cv::LINE_8, kShift);
  }

  // Arm from the base (bottom centre) to the end effector.
  const double ex = w.x + px, ey = w.y + py;
  const double scale = 0.75 + 0.5 * w.z;  // depth seen as apparent size
  const int thick = std::max(1, int(size * 0.05 * scale));
  cv::line(*rgb, Px(0.5 + px, 1.05 + py, size), Px(ex, ey, size), st.arm, thick, cv::LINE_AA, kShift);
  cv::line(*label, Px(0.5 + px, 1.05 + py, size), Px(ex, ey, size), kMaskEe, thick, cv::LINE_8, kShift);

  // Gripper: palm and two fingers, rotated by yaw, squashed by roll (width) and pitch (height).
  const double c = std::cos(w.yaw), s = std::sin(w.yaw);
  const double sx = 0.09 * scale * (0.55 + 0.45 * std::cos(w.roll));
  const double sy = 0.09 * scale * (0.55 + 0.45 * std::cos(w.pitch));
  auto tr = [&](double u, double v) { return Px(ex + (u * sx) * c - (v * sy) * s, ey + (u * sx) * s + (v * sy) * c, size); };
  const double open = 0.25 + 0.55 * w.opening;
  std::array<std::array<double, 4>, 3> parts = {{{-1.0, 1.0, -0.35, 0.15},              // palm
                                                 {-open - 0.25, -open, 0.15, 1.0},      // finger 1
                                                 {open, open + 0.25, 0.15, 1.0}}};      // finger 2
  for (const auto& p : parts) {
    std::array<cv::Point, 4> q = {tr(p[0], p[2]), tr(p[1], p[2]), tr(p[1], p[3]), tr(p[0], p[3])};
    cv::fillConvexPoly(*rgb, q.data(), 4, st.gripper, cv::LINE_AA, kShift);
    cv::fillConvexPoly(*label, q.data(), 4, kMaskEe, cv::LINE_8, kShift);
  }

  // Distractor on top of everything (it flies over the table).
  const double r = 0.045;
  cv::circle(*rgb, Px(w.dx_ + px, w.dy_ + py, size), int(r * size * (1 << kShift)), st.distractor, cv::FILLED, cv::LINE_AA,
             kShift);
  cv::circle(*label, Px(w.dx_ + px, w.dy_ + py, size), int(r * size * (1 << kShift)), kMaskDistractor, cv::FILLED,
             cv::LINE_8, kShift);

  // Appearance drift: global brightness and a warm/cold tint.
  const float l = float(w.light), h = float(w.hue);
  cv::Matx33f tint(l * (1 + h), 0, 0, 0, l, 0, 0, 0, l * (1 - h));
  cv::transform(*rgb, *rgb, tint);
}

}  // namespace

Episode GenerateSynthEpisode(const pb::SynthConfig& cfg, int size, SynthSplit split, int64_t index) {
  GDLAM_ASSERT(size >= 8, "image size {}", size);
  const uint64_t seed = cfg.seed() * 2 + (split == SynthSplit::kOod ? 1 : 0);
  const uint64_t ep = uint64_t(index);
  // One stream per cause: nothing one cause draws can change what another draws.
  Rng r_ee(seed, ep, kEe), r_rot(seed, ep, kEeRot), r_grip(seed, ep, kGripper), r_obj(seed, ep, kObject),
      r_pan(seed, ep, kPan), r_dis(seed, ep, kDistractor), r_app(seed, ep, kAppearance), r_lay(seed, ep, kLayout);
  const Style st = MakeStyle(split, r_lay);
  const cv::Mat table = MakeTable(st, size, r_lay);
  const double obj_half = r_lay.Uniform(0.06, 0.09);

  const double tau = cfg.smoothness();
  Ou vx(tau, cfg.ee_speed()), vy(tau, cfg.ee_speed()), vz(tau, cfg.ee_speed() * 2);
  Ou vr(tau, cfg.ee_rot_speed()), vp(tau, cfg.ee_rot_speed()), vyaw(tau, cfg.ee_rot_speed());
  Ou vpx(tau * 2, cfg.pan_speed()), vpy(tau * 2, cfg.pan_speed());
  Ou vdx(tau / 2, cfg.distractor_speed()), vdy(tau / 2, cfg.distractor_speed());
  Ou vl(tau * 4, cfg.drift_speed()), vh(tau * 4, cfg.drift_speed());

  World w;
  w.x = r_ee.Uniform(0.2, 0.8);
  w.y = r_ee.Uniform(0.2, 0.8);
  w.z = r_ee.Uniform(0.2, 0.8);
  w.roll = r_rot.Uniform(-0.4, 0.4);
  w.pitch = r_rot.Uniform(-0.4, 0.4);
  w.yaw = r_rot.Uniform(-kPi, kPi);
  w.gripper_cmd = r_grip.Uniform() < 0.5 ? 1 : 0;
  w.opening = w.gripper_cmd;
  w.ox = r_obj.Uniform(st.object_lo, st.object_hi);
  w.oy = r_obj.Uniform(st.object_lo, st.object_hi);
  w.dx_ = r_dis.Uniform(0.1, 0.9);
  w.dy_ = r_dis.Uniform(0.1, 0.9);
  w.light = 1 + r_app.Uniform(-0.1, 0.1);
  w.hue = r_app.Uniform(-0.05, 0.05);

  Episode out;
  const int64_t T = cfg.episode_length();
  const size_t plane = size_t(size) * size_t(size);
  const auto& names = SynthFactorNames();
  const size_t K = names.size();
  out.num_frames = T;
  out.height = out.width = size;
  out.frames.resize(size_t(T) * plane * 3);
  out.masks.resize(size_t(T) * plane);
  out.action_dim = kSynthActionDim;
  out.actions.resize(size_t(T) * kSynthActionDim);
  out.factor_names = names;
  out.factor_reduce.assign(K, "sum");
  out.factor_reduce[6] = "last";  // gripper is a command state, as in Appendix B
  out.factors.resize(size_t(T) * K);
  out.mask_names = SynthMaskNames();
  out.fps = 10;
  out.split = split == SynthSplit::kId ? "id" : "ood";
  out.source = fmt::format("gdlam synth seed={} episode={} split={}", cfg.seed(), index, out.split);

  cv::Mat label(size, size, CV_8UC1);
  for (int64_t t = 0; t < T; ++t) {
    cv::Mat rgb(size, size, CV_8UC3, out.frames.data() + size_t(t) * plane * 3);
    DrawScene(w, st, table, size, obj_half, &rgb, &label);
    uint8_t* mask = out.masks.data() + size_t(t) * plane;
    for (size_t i = 0; i < plane; ++i) mask[i] = label.data[i] ? label.data[i] : uint8_t(kMaskBackground);

    // Step every cause on its own stream; the executed deltas are the factors of step t.
    vx.Step(r_ee), vy.Step(r_ee), vz.Step(r_ee);
    const double ee_dx = Bounded(&w.x, &vx, 0.12, 0.88);
    const double ee_dy = Bounded(&w.y, &vy, 0.12, 0.88);
    const double ee_dz = Bounded(&w.z, &vz, 0.0, 1.0);
    vr.Step(r_rot), vp.Step(r_rot), vyaw.Step(r_rot);
    const double droll = Bounded(&w.roll, &vr, -0.8, 0.8);
    const double dpitch = Bounded(&w.pitch, &vp, -0.8, 0.8);
    const double dyaw = vyaw.v;
    w.yaw += dyaw;
    if (r_grip.Uniform() < cfg.gripper_toggle_p()) w.gripper_cmd = 1 - w.gripper_cmd;
    const double grip = w.gripper_cmd;
    w.opening += 0.5 * (w.gripper_cmd - w.opening);

    // The object moves only while the gripper touches it, in a direction from its own stream.
    const double push_angle = r_obj.Uniform(0, 2 * kPi);
    const double dist = std::hypot(w.x - w.ox, w.y - w.oy);
    double odx = 0, ody = 0;
    if (dist < obj_half + 0.06) {
      odx = cfg.push_speed() * std::cos(push_angle);
      ody = cfg.push_speed() * std::sin(push_angle);
      if (w.ox + odx < 0.1 || w.ox + odx > 0.9) odx = -odx;
      if (w.oy + ody < 0.1 || w.oy + ody > 0.9) ody = -ody;
      w.ox += odx;
      w.oy += ody;
    }
    vpx.Step(r_pan), vpy.Step(r_pan);
    const double pdx = Bounded(&w.pan_x, &vpx, -0.12, 0.12);
    const double pdy = Bounded(&w.pan_y, &vpy, -0.12, 0.12);
    vdx.Step(r_dis), vdy.Step(r_dis);
    const double ddx = Bounded(&w.dx_, &vdx, 0.05, 0.95);
    const double ddy = Bounded(&w.dy_, &vdy, 0.05, 0.95);
    vl.Step(r_app), vh.Step(r_app);
    const double dl = Bounded(&w.light, &vl, 0.75, 1.25);
    const double dh = Bounded(&w.hue, &vh, -0.15, 0.15);

    float* a = out.actions.data() + size_t(t) * kSynthActionDim;
    const double act[kSynthActionDim] = {ee_dx, ee_dy, ee_dz, droll, dpitch, dyaw, grip};
    for (int k = 0; k < kSynthActionDim; ++k) a[k] = float(act[k]);
    float* f = out.factors.data() + size_t(t) * K;
    const double fac[] = {ee_dx, ee_dy, ee_dz, droll, dpitch, dyaw, grip, odx, ody, pdx, pdy, ddx, ddy, dl, dh};
    static_assert(sizeof(fac) / sizeof(fac[0]) == 15, "one value per factor name");
    for (size_t k = 0; k < K; ++k) f[k] = float(fac[k]);
  }
  return out;
}

SynthSummary WriteSynthDataset(const pb::Config& cfg, const std::string& out_dir, SynthSplit split) {
  const auto t0 = std::chrono::steady_clock::now();
  WriterOptions wo{cfg.data().chunk_frames(), cfg.data().compression_level()};
  DatasetWriter writer(out_dir, cfg.data().episodes_per_file(), wo);
  SynthSummary sum;
  for (int64_t e = 0; e < cfg.synth().num_episodes(); ++e) {
    Episode ep = GenerateSynthEpisode(cfg.synth(), cfg.data().image_size(), split, e);
    sum.frames += ep.num_frames;
    writer.Add(ep);
  }
  sum.episodes = writer.episodes();
  sum.files = writer.Commit();
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return sum;
}

int64_t WriteSynthVideo(const pb::Config& cfg, const std::string& path, SynthSplit split, int episodes) {
  namespace fs = std::filesystem;
  const int size = cfg.data().image_size();
  const bool mp4 = fs::path(path).extension() == ".mp4";
  std::error_code ec;
  if (!fs::path(path).parent_path().empty()) fs::create_directories(fs::path(path).parent_path(), ec);
  AtomicFile video(path);
  // The temporary name keeps the real extension last so FFmpeg picks the right container; the
  // guard removes it if anything below throws.
  const std::string temp = video.temp_path() + fs::path(path).extension().string();
  struct RemoveOnExit {
    std::string p;
    ~RemoveOnExit() { std::remove(p.c_str()); }
  } guard{temp};
  cv::VideoWriter writer(temp, cv::CAP_FFMPEG, mp4 ? cv::VideoWriter::fourcc('m', 'p', '4', 'v')
                                                   : cv::VideoWriter::fourcc('M', 'J', 'P', 'G'),
                         10, cv::Size(size, size));
  GDLAM_CHECK(writer.isOpened(), "{}: cannot open a video writer (is the directory writable?)", path);
  std::string csv = "ee_dx,ee_dy,ee_dz,ee_droll,ee_dpitch,ee_dyaw,gripper\n";
  int64_t frames = 0;
  cv::Mat bgr;
  for (int e = 0; e < episodes; ++e) {
    const Episode ep = GenerateSynthEpisode(cfg.synth(), size, split, e);
    for (int64_t t = 0; t < ep.num_frames; ++t, ++frames) {
      cv::Mat rgb(size, size, CV_8UC3, const_cast<uint8_t*>(ep.frames.data()) + size_t(t) * size_t(size * size * 3));
      cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
      writer.write(bgr);
      const float* a = ep.actions.data() + size_t(t) * kSynthActionDim;
      csv += fmt::format("{},{},{},{},{},{},{}\n", a[0], a[1], a[2], a[3], a[4], a[5], a[6]);
    }
  }
  writer.release();
  fs::rename(temp, video.temp_path(), ec);
  GDLAM_CHECK(!ec, "{}: cannot finish the video: {}", path, ec.message());
  // Sidecar first: a committed video always has its actions beside it.
  WriteFileAtomic((fs::path(path).parent_path() / (fs::path(path).stem().string() + ".actions.csv")).string(), csv);
  video.Commit();
  return frames;
}

}  // namespace gdlam::data
