#include "data/synth_world.h"

#include <opencv2/core.hpp>     // cv::Mat
#include <opencv2/imgproc.hpp>  // cv::fillConvexPoly, cv::convexHull, cv::warpAffine, cv::circle, cv::line
#include <opencv2/videoio.hpp>  // cv::VideoWriter

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdlib>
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
  cv::Scalar marker;     // version 2: the marked finger tip and the mast's tip
  cv::Scalar pointer;    // version 2: the mast, in a colour nothing else has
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
    s.marker = cv::Scalar(250, 200, 0);
    s.pointer = cv::Scalar(20, 200, 90);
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
    s.marker = cv::Scalar(0, 220, 255);
    s.pointer = cv::Scalar(255, 110, 0);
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

// Where each cause may go, frame units: walls bound a random walk, init is where an episode
// starts. The whole frame by default (DESIGN 6); with synth.fixed_regions each cause has its
// own part and its drawing is clipped to it.
struct Box {
  double x_lo, x_hi, y_lo, y_hi;
};
struct Layout {
  Box ee, ee_init, object, object_init, distractor, distractor_init;
  double base_x = 0.5;          // arm base (its y is 1.05, below the frame)
  bool fixed = false;           // synth.fixed_regions
  cv::Rect ee_px, object_px, distractor_px;  // pixels each cause's drawing is clipped to
};

// A position inside `from` carried to the same place inside `to`.
double Carry(double v, double from_lo, double from_hi, double to_lo, double to_hi) {
  return to_lo + (v - from_lo) / (from_hi - from_lo) * (to_hi - to_lo);
}

Layout MakeLayout(bool fixed, const Style& st, int size) {
  Layout l;
  const cv::Rect whole(0, 0, size, size);
  if (!fixed) {
    l.ee = {0.12, 0.88, 0.12, 0.88};
    l.ee_init = {0.2, 0.8, 0.2, 0.8};
    l.object = {0.1, 0.9, 0.1, 0.9};
    l.object_init = {st.object_lo, st.object_hi, st.object_lo, st.object_hi};
    l.distractor = {0.05, 0.95, 0.05, 0.95};
    l.distractor_init = {0.1, 0.9, 0.1, 0.9};
    l.ee_px = l.object_px = l.distractor_px = whole;
    return l;
  }
  // End effector: the left half (the arm needs the frame's height); object: the top-right
  // quadrant; distractor: the bottom-right one. Halves fall on patch borders at 64 and 224 px.
  // The object and distractor walls keep their whole shape inside (half size at most 0.09 and
  // 0.045); the gripper is larger than its half, so it is clipped near the walls.
  const int h = size / 2;
  l.fixed = true;
  l.base_x = 0.25;
  l.ee = {0.15, 0.35, 0.12, 0.88};
  l.ee_init = {0.2, 0.3, 0.2, 0.8};
  l.object = {0.6, 0.9, 0.1, 0.4};
  // The split's start range, carried from the whole frame's walls (0.1..0.9) into the region's.
  l.object_init = {Carry(st.object_lo, 0.1, 0.9, 0.6, 0.9), Carry(st.object_hi, 0.1, 0.9, 0.6, 0.9),
                   Carry(st.object_lo, 0.1, 0.9, 0.1, 0.4), Carry(st.object_hi, 0.1, 0.9, 0.1, 0.4)};
  l.distractor = {0.55, 0.95, 0.55, 0.95};
  l.distractor_init = {0.6, 0.9, 0.6, 0.9};
  l.ee_px = cv::Rect(0, 0, h, size);
  l.object_px = cv::Rect(h, 0, size - h, h);
  l.distractor_px = cv::Rect(h, h, size - h, size - h);
  return l;
}

// Everything about an episode that does not change over it.
struct Scene {
  Style st;
  cv::Mat table;
  double obj_half;
  Layout lay, whole;  // the layout in use, and the whole-frame one (the same without fixed regions)
  int version;
};

// One stream per cause: nothing one cause draws can change what another draws.
struct Streams {
  Rng ee, rot, grip, obj, pan, dis, app, lay;
};

Streams MakeStreams(const pb::SynthConfig& cfg, SynthSplit split, int64_t index) {
  const uint64_t seed = cfg.seed() * 2 + (split == SynthSplit::kOod ? 1 : 0);
  const uint64_t ep = uint64_t(index);
  return {Rng(seed, ep, kEe),  Rng(seed, ep, kEeRot),      Rng(seed, ep, kGripper),    Rng(seed, ep, kObject),
          Rng(seed, ep, kPan), Rng(seed, ep, kDistractor), Rng(seed, ep, kAppearance), Rng(seed, ep, kLayout)};
}

Scene MakeScene(const pb::SynthConfig& cfg, int size, SynthSplit split, Streams* r) {
  Scene sc;
  sc.st = MakeStyle(split, r->lay);
  sc.table = MakeTable(sc.st, size, r->lay);
  sc.obj_half = r->lay.Uniform(0.06, 0.09);
  sc.lay = MakeLayout(cfg.fixed_regions(), sc.st, size);
  sc.whole = MakeLayout(false, sc.st, size);
  sc.version = cfg.world_version();
  return sc;
}

World StartWorld(const Layout& l, double yaw_limit, Streams* r) {
  World w;
  w.x = r->ee.Uniform(l.ee_init.x_lo, l.ee_init.x_hi);
  w.y = r->ee.Uniform(l.ee_init.y_lo, l.ee_init.y_hi);
  w.z = r->ee.Uniform(0.2, 0.8);
  w.roll = r->rot.Uniform(-0.4, 0.4);
  w.pitch = r->rot.Uniform(-0.4, 0.4);
  // One draw either way: every other cause's stream stays as it was.
  w.yaw = yaw_limit > 0 ? r->rot.Uniform(-yaw_limit / 2, yaw_limit / 2) : r->rot.Uniform(-kPi, kPi);
  w.gripper_cmd = r->grip.Uniform() < 0.5 ? 1 : 0;
  w.opening = w.gripper_cmd;
  w.ox = r->obj.Uniform(l.object_init.x_lo, l.object_init.x_hi);
  w.oy = r->obj.Uniform(l.object_init.y_lo, l.object_init.y_hi);
  w.dx_ = r->dis.Uniform(l.distractor_init.x_lo, l.distractor_init.x_hi);
  w.dy_ = r->dis.Uniform(l.distractor_init.y_lo, l.distractor_init.y_hi);
  w.light = 1 + r->app.Uniform(-0.1, 0.1);
  w.hue = r->app.Uniform(-0.05, 0.05);
  return w;
}

// Distance between the gripper and the object for the contact test. With fixed regions the two
// never meet, so each is first carried from its region's walls to the whole frame's: the
// gripper "touches" the object where it would in the default layout, about as often.
double ContactDistance(const Scene& sc, const World& w) {
  if (!sc.lay.fixed) return std::hypot(w.x - w.ox, w.y - w.oy);
  const Box &e = sc.lay.ee, &o = sc.lay.object, &we = sc.whole.ee, &wo = sc.whole.object;
  return std::hypot(Carry(w.x, e.x_lo, e.x_hi, we.x_lo, we.x_hi) - Carry(w.ox, o.x_lo, o.x_hi, wo.x_lo, wo.x_hi),
                    Carry(w.y, e.y_lo, e.y_hi, we.y_lo, we.y_hi) - Carry(w.oy, o.y_lo, o.y_hi, wo.y_lo, wo.y_hi));
}

// A cause's drawing target: a view of the frame and mask clipped to its region, and the
// region's corner so frame coordinates land in the right pixel.
struct Canvas {
  cv::Mat rgb, label;
  cv::Point corner;
};
Canvas Clip(cv::Mat* rgb, cv::Mat* label, const cv::Rect& px) { return {(*rgb)(px), (*label)(px), px.tl()}; }

constexpr int kShift = 4;  // sub-pixel bits for OpenCV drawing
cv::Point Px(double x, double y, int size, cv::Point corner = {}) {
  return cv::Point(int(std::lround(x * size * (1 << kShift))) - (corner.x << kShift),
                   int(std::lround(y * size * (1 << kShift))) - (corner.y << kShift));
}

// Depth seen as apparent size. Version 2: a one-std depth step (0.04) grows the gripper's
// 28 px length (scale 1, 64 px) by 1.3 px; at z = 1 it spans 0.74 of the frame.
double ApparentScale(int version, double z) { return version == 1 ? 0.75 + 0.5 * z : 0.5 + 1.2 * z; }

// Version 1: palm and two fingers, rotated by yaw, squashed by roll (width) and pitch (height).
void DrawGripperV1(const World& w, const Style& st, double ex, double ey, double scale, int size, Canvas* cv) {
  const double c = std::cos(w.yaw), s = std::sin(w.yaw);
  const double sx = 0.09 * scale * (0.55 + 0.45 * std::cos(w.roll));
  const double sy = 0.09 * scale * (0.55 + 0.45 * std::cos(w.pitch));
  auto tr = [&](double u, double v) {
    return Px(ex + (u * sx) * c - (v * sy) * s, ey + (u * sx) * s + (v * sy) * c, size, cv->corner);
  };
  const double open = 0.25 + 0.55 * w.opening;
  std::array<std::array<double, 4>, 3> parts = {{{-1.0, 1.0, -0.35, 0.15},              // palm
                                                 {-open - 0.25, -open, 0.15, 1.0},      // finger 1
                                                 {open, open + 0.25, 0.15, 1.0}}};      // finger 2
  for (const auto& p : parts) {
    std::array<cv::Point, 4> q = {tr(p[0], p[2]), tr(p[1], p[2]), tr(p[1], p[3]), tr(p[0], p[3])};
    cv::fillConvexPoly(cv->rgb, q.data(), 4, st.gripper, cv::LINE_AA, kShift);
    cv::fillConvexPoly(cv->label, q.data(), 4, kMaskEe, cv::LINE_8, kShift);
  }
}

// Version 2: the gripper as 3-D boxes in its own frame (u across the palm, v along the fingers,
// w towards the camera, units of 0.1 frame at scale 1), turned by yaw about its own axis w and
// then by roll and pitch about the camera's vertical and horizontal axes, projected
// orthographically. A flat drawing shows roll and pitch only through cos (even), so a mast in
// its own colour stands out of the palm along w: yaw leaves w where it is, so the mast's tip
// moves sideways under roll and up or down under pitch, to first order, with the sign, whatever
// the yaw. A tail along -v reaches 21 px from the centre (scale 1, 64 px), so a 0.06 rad yaw step
// moves it by a pixel; the mast is as long, for roll and pitch. The marked finger tip breaks the
// left-right mirror symmetry.
void DrawGripperV2(const World& w, const Style& st, double ex, double ey, double scale, int size, Canvas* cv) {
  const double cr = std::cos(w.roll), sr = std::sin(w.roll), cp = std::cos(w.pitch), sp = std::sin(w.pitch);
  const cv::Matx33d roll(cr, 0, sr, 0, 1, 0, -sr, 0, cr), pitch(1, 0, 0, 0, cp, -sp, 0, sp, cp);
  const cv::Matx33d yaw(std::cos(w.yaw), -std::sin(w.yaw), 0, std::sin(w.yaw), std::cos(w.yaw), 0, 0, 0, 1);
  const cv::Matx33d rot = pitch * roll * yaw;
  const double unit = 0.1 * scale;
  auto project = [&](const cv::Vec3d& p) {
    const cv::Vec3d q = rot * p;
    return Px(ex + unit * q[0], ey + unit * q[1], size, cv->corner);
  };
  // An axis-aligned box [lo, hi] in the gripper's frame, drawn as the hull of its projected
  // corners; parts are drawn back to front in a fixed order (the mast last: it faces the camera).
  auto box = [&](const cv::Vec3d& lo, const cv::Vec3d& hi, const cv::Scalar& colour) {
    std::vector<cv::Point> corners, hull;
    for (int k = 0; k < 8; ++k) corners.push_back(project({k & 1 ? hi[0] : lo[0], k & 2 ? hi[1] : lo[1], k & 4 ? hi[2] : lo[2]}));
    cv::convexHull(corners, hull);
    cv::fillConvexPoly(cv->rgb, hull, colour, cv::LINE_AA, kShift);
    cv::fillConvexPoly(cv->label, hull, kMaskEe, cv::LINE_8, kShift);
  };
  const double open = 0.25 + 0.55 * w.opening, reach = 3.0;
  box({-1.0, -0.35, -0.2}, {1.0, 0.15, 0.2}, st.gripper);                // palm
  box({-0.15, -0.35 - reach, -0.15}, {0.15, -0.35, 0.15}, st.arm);       // tail
  box({-open - 0.25, 0.15, -0.15}, {-open, 1.0, 0.15}, st.gripper);      // finger 1
  box({open, 0.15, -0.15}, {open + 0.25, 1.0, 0.15}, st.gripper);        // finger 2
  box({open - 0.02, 0.7, -0.17}, {open + 0.27, 1.02, 0.17}, st.marker);  // its marked tip
  box({-0.15, -0.15, 0.2}, {0.15, 0.15, 0.2 + reach}, st.pointer);       // mast
  const cv::Point tip = project({0, 0, 0.2 + reach});
  const int radius = int(0.35 * unit * size * (1 << kShift));
  cv::circle(cv->rgb, tip, radius, st.marker, cv::FILLED, cv::LINE_AA, kShift);
  cv::circle(cv->label, tip, radius, kMaskEe, cv::FILLED, cv::LINE_8, kShift);
}

void DrawScene(const Scene& sc, const World& w, int size, cv::Mat* rgb, cv::Mat* label) {
  const Style& st = sc.st;
  const Layout& lay = sc.lay;
  const double obj_half = sc.obj_half;
  // Camera/base pan: the table and everything on it shift together (with fixed regions, only
  // the table: nothing may cross into another cause's region).
  const double off = (sc.table.cols - size) / 2.0;
  cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, -(off - w.pan_x * size), 0, 1, -(off - w.pan_y * size));
  cv::warpAffine(sc.table, *rgb, m, cv::Size(size, size), cv::INTER_LINEAR, cv::BORDER_REFLECT);
  label->setTo(0);
  const double px = lay.fixed ? 0.0 : w.pan_x, py = lay.fixed ? 0.0 : w.pan_y;

  // Object (drawn first: the arm passes over it).
  Canvas cobj = Clip(rgb, label, lay.object_px);
  const double ox = w.ox + px, oy = w.oy + py;
  if (st.round_object) {
    const cv::Point c = Px(ox, oy, size, cobj.corner);
    cv::circle(cobj.rgb, c, int(obj_half * size * (1 << kShift)), st.object, cv::FILLED, cv::LINE_AA, kShift);
    cv::circle(cobj.label, c, int(obj_half * size * (1 << kShift)), kMaskObject, cv::FILLED, cv::LINE_8, kShift);
  } else {
    std::array<cv::Point, 4> q = {
        Px(ox - obj_half, oy - obj_half, size, cobj.corner), Px(ox + obj_half, oy - obj_half, size, cobj.corner),
        Px(ox + obj_half, oy + obj_half, size, cobj.corner), Px(ox - obj_half, oy + obj_half, size, cobj.corner)};
    cv::fillConvexPoly(cobj.rgb, q.data(), 4, st.object, cv::LINE_AA, kShift);
    cv::fillConvexPoly(cobj.label, q.data(), 4, kMaskObject, cv::LINE_8, kShift);
  }

  // Arm from the base (bottom centre) to the end effector.
  Canvas cee = Clip(rgb, label, lay.ee_px);
  const double ex = w.x + px, ey = w.y + py;
  const double scale = ApparentScale(sc.version, w.z);
  const int thick = std::max(1, int(size * 0.05 * scale));
  const cv::Point base = Px(lay.base_x + px, 1.05 + py, size, cee.corner), hand = Px(ex, ey, size, cee.corner);
  cv::line(cee.rgb, base, hand, st.arm, thick, cv::LINE_AA, kShift);
  cv::line(cee.label, base, hand, kMaskEe, thick, cv::LINE_8, kShift);
  if (sc.version == 1)
    DrawGripperV1(w, st, ex, ey, scale, size, &cee);
  else
    DrawGripperV2(w, st, ex, ey, scale, size, &cee);

  // Distractor on top of everything (it flies over the table).
  Canvas cdis = Clip(rgb, label, lay.distractor_px);
  const double r = 0.045;
  const cv::Point d = Px(w.dx_ + px, w.dy_ + py, size, cdis.corner);
  cv::circle(cdis.rgb, d, int(r * size * (1 << kShift)), st.distractor, cv::FILLED, cv::LINE_AA, kShift);
  cv::circle(cdis.label, d, int(r * size * (1 << kShift)), kMaskDistractor, cv::FILLED, cv::LINE_8, kShift);

  // Appearance drift: global brightness and a warm/cold tint.
  const float l = float(w.light), h = float(w.hue);
  cv::Matx33f tint(l * (1 + h), 0, 0, 0, l, 0, 0, 0, l * (1 - h));
  cv::transform(*rgb, *rgb, tint);
}

// The label image as the stored mask: a cause's bit, or the background's where none is drawn.
void StoreMask(const cv::Mat& label, uint8_t* mask) {
  for (size_t i = 0; i < label.total(); ++i) mask[i] = label.data[i] ? label.data[i] : uint8_t(kMaskBackground);
}

}  // namespace

Episode GenerateSynthEpisode(const pb::SynthConfig& cfg, int size, SynthSplit split, int64_t index) {
  GDLAM_ASSERT(size >= 8, "image size {}", size);
  Streams r = MakeStreams(cfg, split, index);
  const Scene sc = MakeScene(cfg, size, split, &r);
  const Layout& lay = sc.lay;
  const double obj_half = sc.obj_half;

  const double tau = cfg.smoothness();
  Ou vx(tau, cfg.ee_speed()), vy(tau, cfg.ee_speed()), vz(tau, cfg.ee_speed() * 2);
  Ou vr(tau, cfg.ee_rot_speed()), vp(tau, cfg.ee_rot_speed()), vyaw(tau, cfg.ee_rot_speed());
  Ou vpx(tau * 2, cfg.pan_speed()), vpy(tau * 2, cfg.pan_speed());
  Ou vdx(tau / 2, cfg.distractor_speed()), vdy(tau / 2, cfg.distractor_speed());
  Ou vl(tau * 4, cfg.drift_speed()), vh(tau * 4, cfg.drift_speed());
  World w = StartWorld(lay, cfg.yaw_limit(), &r);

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
    DrawScene(sc, w, size, &rgb, &label);
    StoreMask(label, out.masks.data() + size_t(t) * plane);

    // Step every cause on its own stream; the executed deltas are the factors of step t.
    vx.Step(r.ee), vy.Step(r.ee), vz.Step(r.ee);
    const double ee_dx = Bounded(&w.x, &vx, lay.ee.x_lo, lay.ee.x_hi);
    const double ee_dy = Bounded(&w.y, &vy, lay.ee.y_lo, lay.ee.y_hi);
    const double ee_dz = Bounded(&w.z, &vz, 0.0, 1.0);
    vr.Step(r.rot), vp.Step(r.rot), vyaw.Step(r.rot);
    const double droll = Bounded(&w.roll, &vr, -0.8, 0.8);
    const double dpitch = Bounded(&w.pitch, &vp, -0.8, 0.8);
    const double yaw_wall = cfg.yaw_limit() > 0 ? cfg.yaw_limit() : HUGE_VAL;  // 0: no wall, the whole circle
    const double dyaw = Bounded(&w.yaw, &vyaw, -yaw_wall, yaw_wall);
    if (r.grip.Uniform() < cfg.gripper_toggle_p()) w.gripper_cmd = 1 - w.gripper_cmd;
    const double grip = w.gripper_cmd;
    w.opening += 0.5 * (w.gripper_cmd - w.opening);

    // The object moves only while the gripper touches it, in a direction from its own stream.
    const double push_angle = r.obj.Uniform(0, 2 * kPi);
    const double dist = ContactDistance(sc, w);
    double odx = 0, ody = 0;
    if (dist < obj_half + 0.06) {
      odx = cfg.push_speed() * std::cos(push_angle);
      ody = cfg.push_speed() * std::sin(push_angle);
      if (w.ox + odx < lay.object.x_lo || w.ox + odx > lay.object.x_hi) odx = -odx;
      if (w.oy + ody < lay.object.y_lo || w.oy + ody > lay.object.y_hi) ody = -ody;
      w.ox += odx;
      w.oy += ody;
    }
    vpx.Step(r.pan), vpy.Step(r.pan);
    const double pdx = Bounded(&w.pan_x, &vpx, -0.12, 0.12);
    const double pdy = Bounded(&w.pan_y, &vpy, -0.12, 0.12);
    vdx.Step(r.dis), vdy.Step(r.dis);
    const double ddx = Bounded(&w.dx_, &vdx, lay.distractor.x_lo, lay.distractor.x_hi);
    const double ddy = Bounded(&w.dy_, &vdy, lay.distractor.y_lo, lay.distractor.y_hi);
    vl.Step(r.app), vh.Step(r.app);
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

SynthFrame RenderSynthPose(const pb::SynthConfig& cfg, int size, SynthSplit split, int64_t index, const SynthPose& pose) {
  GDLAM_ASSERT(size >= 8, "image size {}", size);
  Streams r = MakeStreams(cfg, split, index);
  const Scene sc = MakeScene(cfg, size, split, &r);
  World w = StartWorld(sc.lay, cfg.yaw_limit(), &r);
  w.x = pose.x, w.y = pose.y, w.z = pose.z;
  w.roll = pose.roll, w.pitch = pose.pitch, w.yaw = pose.yaw;
  w.opening = pose.opening;
  SynthFrame f;
  f.rgb.resize(size_t(size) * size_t(size) * 3);
  f.mask.resize(size_t(size) * size_t(size));
  cv::Mat rgb(size, size, CV_8UC3, f.rgb.data()), label(size, size, CV_8UC1);
  DrawScene(sc, w, size, &rgb, &label);
  StoreMask(label, f.mask.data());
  return f;
}

int ChangedPixels(const SynthFrame& a, const SynthFrame& b, int levels) {
  GDLAM_ASSERT(a.rgb.size() == b.rgb.size(), "frames of {} and {} bytes", a.rgb.size(), b.rgb.size());
  int n = 0;
  for (size_t i = 0; i < a.rgb.size(); i += 3) {
    int d = 0;
    for (size_t c = 0; c < 3; ++c) d = std::max(d, std::abs(int(a.rgb[i + c]) - int(b.rgb[i + c])));
    n += d > levels;
  }
  return n;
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
