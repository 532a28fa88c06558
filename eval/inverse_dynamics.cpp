// Symbols: x = [x_t, x_t1, x_t1 - x_t] on the channel axis [B, 9, H, W] (the difference given
// outright: the action is in what changes); a = the net relative action, standardised with the
// training pairs' mean and std while training, scored in its own units.
#include "eval/inverse_dynamics.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <numeric>
#include <random>
#include <sstream>

#include "common/atomic_file.h"  // WriteFileAtomic
#include "common/crc32c.h"       // Crc32c
#include "common/error.h"        // GDLAM_CHECK
#include "common/progress.h"     // Progress
#include "common/threads.h"      // ChooseThreads
#include "config/config.h"       // Load, LoadFromString, ToText
#include "data/episode_store.h"  // EpisodeStore
#include "data/pair_loader.h"    // PairIndex, FillPairs

namespace gdlam::eval {

NmseSpread GroupBootstrapNmse(const torch::Tensor& pred, const torch::Tensor& truth, const torch::Tensor& groups,
                              int resamples, uint64_t seed) {
  GDLAM_CHECK(pred.dim() == 2 && pred.sizes() == truth.sizes(), "bootstrap: predictions ({} values) and truth ({}) differ in shape",
              pred.numel(), truth.numel());
  GDLAM_CHECK(groups.dim() == 1 && groups.size(0) == pred.size(0), "bootstrap: {} groups for {} pairs",
              groups.numel(), pred.size(0));
  GDLAM_CHECK(resamples >= 2, "bootstrap: {} resamples are too few (need at least 2)", resamples);
  const int64_t A = pred.size(1);
  // Each group's pair count and sums (squared error, truth, truth squared) per dimension: a draw's
  // NMSE is a function of its groups' sums weighted by how often each was drawn.
  const auto [ids, inverse, counts] = torch::unique_dim(groups.to(torch::kLong), 0, /*sorted=*/true, /*return_inverse=*/true);
  const int64_t G = ids.numel();
  const auto opts = torch::TensorOptions().dtype(torch::kDouble);
  const auto y = truth.to(torch::kDouble);
  const auto stats = torch::zeros({G, 1 + 3 * A}, opts);
  stats.index_add_(0, inverse, torch::cat({torch::ones({pred.size(0), 1}, opts), (pred - truth).to(torch::kDouble).pow(2),
                                           y, y.pow(2)}, 1));
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int64_t> pick(0, G - 1);
  const auto w = torch::zeros({resamples, G}, opts);
  auto wa = w.accessor<double, 2>();
  for (int r = 0; r < resamples; ++r)
    for (int64_t g = 0; g < G; ++g) wa[r][pick(rng)] += 1;
  const auto sums = w.matmul(stats);  // [R, 1 + 3A]
  const auto n = sums.slice(1, 0, 1);
  const auto mse = sums.slice(1, 1, 1 + A) / n;
  const auto m = sums.slice(1, 1 + A, 1 + 2 * A) / n;
  const auto var = (sums.slice(1, 1 + 2 * A, 1 + 3 * A) / n - m.pow(2)).clamp_min(0);  // [R, A]
  const auto nmse = torch::where(var > 0, mse / var, torch::zeros_like(var));
  const auto all_var = var.sum(1);
  const auto all = torch::where(all_var > 0, mse.sum(1) / all_var, torch::zeros_like(all_var));
  NmseSpread out;
  const auto sd = nmse.std(0, /*unbiased=*/false);
  for (int64_t k = 0; k < A; ++k) out.se_per_dim.push_back(sd[k].item<double>());
  out.se = all.std(0, /*unbiased=*/false).item<double>();
  out.groups = G;
  return out;
}

torch::Tensor SegmentMotion(const torch::Tensor& k0, const torch::Tensor& k1) {
  GDLAM_CHECK(k0.dim() == 3 && k0.size(2) == 2 && k0.sizes() == k1.sizes(), "SegmentMotion: points [B, C, 2] twice");
  const int64_t C = k0.size(1);
  const auto ij = torch::triu_indices(C, C, 1, torch::TensorOptions().dtype(torch::kLong));  // [2, P], i < j
  const auto i = ij[0], j = ij[1];
  const auto s0 = k0.index_select(1, j) - k0.index_select(1, i), s1 = k1.index_select(1, j) - k1.index_select(1, i);
  // Lengths kept off 0 by eps (a thirtieth of a pixel at 64 px): bounded values and a finite
  // gradient where two points meet.
  constexpr double kEps = 1e-3;
  const auto len0 = (s0.square().sum(-1) + kEps * kEps).sqrt(), len1 = (s1.square().sum(-1) + kEps * kEps).sqrt();
  const auto cross = s0.select(2, 0) * s1.select(2, 1) - s0.select(2, 1) * s1.select(2, 0);
  return torch::cat({cross / (len0 * len1), (len1 / len0).log()}, 1);  // [B, 2P]
}

Frames::Frames(torch::Tensor floats) : data_(std::move(floats)) {
  GDLAM_CHECK(data_.scalar_type() == torch::kFloat, "inverse dynamics: frames are floats or coded pixels");
}

Frames Frames::Coded(torch::Tensor codes, torch::Tensor table) {
  GDLAM_CHECK(codes.scalar_type() == torch::kByte && codes.dim() == 4 && codes.size(1) == 3 &&
                  table.sizes() == torch::IntArrayRef({3, 256}),
              "inverse dynamics: coded frames are uint8 [n, 3, H, W] with a [3, 256] table");
  Frames f;
  f.data_ = std::move(codes), f.table_ = table.contiguous();
  return f;
}

torch::Tensor Frames::Decode(const torch::Tensor& codes) const {
  const auto channel = torch::arange(3, torch::kLong).mul(256).view({1, 3, 1, 1});
  return table_.take(codes.to(torch::kLong) + channel);  // [k, 3, H, W]: table_[c][code]
}

torch::Tensor Frames::Rows(const torch::Tensor& idx) const {
  const auto rows = data_.index_select(0, idx);
  return coded() ? Decode(rows) : rows;
}

torch::Tensor Frames::Slice(int64_t start, int64_t n) const {
  const auto rows = data_.narrow(0, start, n);
  return coded() ? Decode(rows) : rows;
}

Frames Frames::Select(const torch::Tensor& idx) const {
  Frames f;
  f.data_ = data_.index_select(0, idx), f.table_ = table_;
  return f;
}

// NormalizeFrame itself on a ramp of pixels, so the table holds the loader's floats bit for bit.
torch::Tensor PixelTable(pb::DataConfig::Normalize normalize) {
  std::vector<uint8_t> ramp(256 * 3);
  for (int p = 0; p < 256; ++p)
    for (int c = 0; c < 3; ++c) ramp[size_t(p) * 3 + size_t(c)] = uint8_t(p);
  auto table = torch::empty({3, 256});
  data::NormalizeFrame(ramp.data(), 1, 256, normalize, table.data_ptr<float>());
  return table;
}

namespace {
// The pixels x [B, 3, H, W] came from, or an undefined tensor if some value of x is not its
// pixel's in `table`.
torch::Tensor Encode(const torch::Tensor& x, const torch::Tensor& table) {
  const auto lo = table.select(1, 0).view({1, 3, 1, 1}), hi = table.select(1, 255).view({1, 3, 1, 1});
  const auto codes = ((x - lo) / (hi - lo) * 255).round().clamp(0, 255).to(torch::kByte);
  if (!torch::equal(Frames::Coded(codes, table).Slice(0, x.size(0)), x)) return {};
  return codes;
}
}  // namespace

FrameColumn::FrameColumn(int64_t n, torch::Tensor table) : n_(n), table_(std::move(table)) {}

void FrameColumn::Put(int64_t at, const torch::Tensor& x) {
  GDLAM_CHECK(x.dim() == 4 && at + x.size(0) <= n_, "inverse dynamics: rows {} .. {} of a column of {} frames", at,
              at + x.size(0) - 1, n_);
  if (!data_.defined()) data_ = torch::empty({n_, x.size(1), x.size(2), x.size(3)}, torch::kByte);
  const auto codes = coded_ ? Encode(x, table_) : torch::Tensor();
  if (coded_ && !codes.defined()) {  // some value is not a pixel's: floats from here on
    coded_ = false;
    auto floats = torch::empty(data_.sizes(), torch::kFloat);
    floats.narrow(0, 0, filled_).copy_(Frames::Coded(data_.narrow(0, 0, filled_), table_).Slice(0, filled_));
    data_ = std::move(floats);
  }
  data_.narrow(0, at, x.size(0)).copy_(coded_ ? codes : x);
  filled_ = std::max(filled_, at + x.size(0));
}

Frames FrameColumn::Take() {
  GDLAM_CHECK(data_.defined(), "inverse dynamics: a column of {} frames with none read", n_);
  auto data = std::move(data_);
  return coded_ ? Frames::Coded(std::move(data), table_) : Frames(std::move(data));
}

namespace {

namespace F = torch::nn::functional;

// CoordConv (Liu et al. 2018): the pixel's x and y in [-1, 1] join the channels before each
// stage, so a convolution can weigh a colour by where it is and the pooled features hold
// positions (a centroid is a mean of x times a colour's mask; an extreme, a max). 3x3
// convolutions, GELU after each: a full-resolution stage (9 + 2 -> w, w -> w), then `stages`
// stride-2 stages doubling the channels, two convolutions each but the last, which has one
// (stages = 2: 2w then 4w channels, five convolutions); then the mean and the max over the map
// [B, 2 * w * 2^stages] -> hidden -> hidden -> A. More stages see more of the frame at once: a
// turn of the gripper about its own axis moves parts 20 px apart in opposite directions, which
// two stages (a 15 px receptive field) cannot relate before the pooling. It replaced a plain CNN
// flattened into a linear layer, which read less of the translation and none of the rotations
// (docs/results.md, the supervised ceiling). `group_norm` normalises each convolution's output
// over gcd(channels, 8) channel groups per pair (Wu & He 2018; no running statistics, so
// training and scoring compute the same function). `keypoints` adds each channel's spatial
// soft-argmax (the expected x and y under a softmax over its map; Levine et al. 2016's feature
// points): a channel that finds one part of the gripper gives that part's position to sub-pixel
// precision, and a turn is a function of two parts' positions. `keypoint_motion` finds the points
// in each frame on its own and gives the head what a turn or a change of size is, for every pair
// of points (SegmentMotion): through the pair's joint features a turn of a part about the
// gripper's axis is a product of where a point is and how it moved, which the head would have to
// learn to multiply. Initialised as LibTorch's Conv2d /
// Linear are (U(+-1/sqrt(fan_in))) but from the fit's own generator.
class InverseDynamicsNetImpl : public torch::nn::Module {
 public:
  InverseDynamicsNetImpl(const pb::InverseDynamicsConfig& c, int64_t height, int64_t width, int64_t actions,
                         torch::Generator& gen) {
    const int64_t least = int64_t(1) << c.stages();
    GDLAM_CHECK(height >= least && width >= least,
                "eval.inverse_dynamics.stages {}: {}x{} frames are too small for that many stride-2 stages (at least {} px)",
                c.stages(), height, width, least);
    const int64_t w = c.width();
    motion_ = c.keypoint_motion();
    // (in, out, stride) of each convolution; a stage that changes the channels reads the coordinates.
    std::vector<std::array<int64_t, 3>> convs = {{(motion_ ? 3 : 9) + 2, w, 1}, {w, w, 1}};
    int64_t ch = w;
    for (int s = 0; s < c.stages(); ++s) {
      convs.push_back({ch + 2, 2 * ch, 2});
      ch *= 2;
      if (s + 1 < c.stages()) convs.push_back({ch, ch, 1});
    }
    for (size_t i = 0; i < convs.size(); ++i) {
      const int64_t in = convs[i][0], out = convs[i][1];
      conv_w.push_back(Param("conv" + std::to_string(i) + ".weight", {out, in, 3, 3}, in * 9, gen));
      conv_b.push_back(Param("conv" + std::to_string(i) + ".bias", {out}, in * 9, gen));
      stride.push_back(convs[i][2]);
    }
    keypoints_ = c.keypoints();
    // keypoint_motion: mean and max of f1 and of f1 - f0, the points of frame 0, their
    // displacements (2C each) and two numbers per pair of channels.
    const int64_t feat = motion_ ? 8 * ch + ch * (ch - 1) : (keypoints_ ? 4 : 2) * ch, h = c.hidden();
    fc_w = {Param("fc0.weight", {h, feat}, feat, gen), Param("fc1.weight", {h, h}, h, gen),
            Param("head.weight", {actions, h}, h, gen)};
    fc_b = {Param("fc0.bias", {h}, feat, gen), Param("fc1.bias", {h}, h, gen), Param("head.bias", {actions}, h, gen)};
    if (c.group_norm()) {  // after the rest, so the weights above are drawn as without it
      for (size_t i = 0; i < convs.size(); ++i) {
        const int64_t out = convs[i][1];
        norm_groups.push_back(std::gcd<int64_t>(out, 8));
        norm_w.push_back(register_parameter("norm" + std::to_string(i) + "_weight", torch::ones({out})));
        norm_b.push_back(register_parameter("norm" + std::to_string(i) + "_bias", torch::zeros({out})));
      }
    }
  }

  torch::Tensor forward(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
    std::vector<torch::Tensor> pooled;
    if (motion_) {  // both frames through the same convolutions, as one batch
      const int64_t B = x_t.size(0);
      const auto f = Convolutions(torch::cat({x_t, x_t1}, 0));  // [2B, C, h, w]
      const auto k = Keypoints(f);                              // [2B, C, 2]
      const auto f0 = f.slice(0, 0, B), f1 = f.slice(0, B), k0 = k.slice(0, 0, B), k1 = k.slice(0, B);
      const auto df = f1 - f0;
      pooled = {f1.mean({2, 3}), f1.amax({2, 3}), df.mean({2, 3}), df.amax({2, 3}), k0.flatten(1),
                (k1 - k0).flatten(1), SegmentMotion(k0, k1)};
    } else {
      const auto x = Convolutions(torch::cat({x_t, x_t1, x_t1 - x_t}, 1));  // from [B, 9, H, W]
      pooled = {x.mean({2, 3}), x.amax({2, 3})};                           // [B, C] each
      if (keypoints_) {  // every channel's x, then every channel's y
        const auto k = Keypoints(x);
        pooled.push_back(k.select(2, 0)), pooled.push_back(k.select(2, 1));
      }
    }
    auto x = torch::cat(pooled, 1);
    for (size_t i = 0; i + 1 < fc_w.size(); ++i) x = F::gelu(F::linear(x, fc_w[i], fc_b[i]));
    return F::linear(x, fc_w.back(), fc_b.back());  // [B, A]
  }

  std::vector<torch::Tensor> conv_w, conv_b, fc_w, fc_b;
  std::vector<int64_t> stride;
  std::vector<torch::Tensor> norm_w, norm_b;  // group_norm: GroupNorm of each convolution's output
  std::vector<int64_t> norm_groups;
  bool keypoints_ = false, motion_ = false;

 private:
  torch::Tensor Convolutions(torch::Tensor x) const {
    for (size_t i = 0; i < conv_w.size(); ++i) {
      if (i % 2 == 0) x = WithCoordinates(x);  // before every stage's first convolution
      x = F::conv2d(x, conv_w[i], F::Conv2dFuncOptions().bias(conv_b[i]).stride(stride[i]).padding(1));
      if (!norm_w.empty()) x = torch::group_norm(x, norm_groups[i], norm_w[i], norm_b[i]);
      x = F::gelu(x);
    }
    return x;
  }
  // Each channel's expected position (x, y in [-1, 1]) under the softmax over its map: [B, C, 2].
  static torch::Tensor Keypoints(const torch::Tensor& x) {
    const int64_t H = x.size(2), W = x.size(3);
    const auto p = torch::softmax(x.flatten(2), 2).view_as(x);  // [B, C, H, W]
    return torch::stack({(p.sum(2) * torch::linspace(-1, 1, W, x.options())).sum(-1),
                         (p.sum(3) * torch::linspace(-1, 1, H, x.options())).sum(-1)},
                        -1);
  }
  static torch::Tensor WithCoordinates(const torch::Tensor& x) {
    const int64_t B = x.size(0), H = x.size(2), W = x.size(3);
    const auto o = x.options();
    const auto gx = torch::linspace(-1, 1, W, o).view({1, 1, 1, W}).expand({B, 1, H, W});
    const auto gy = torch::linspace(-1, 1, H, o).view({1, 1, H, 1}).expand({B, 1, H, W});
    return torch::cat({x, gx, gy}, 1);
  }
  torch::Tensor Param(const std::string& name, std::vector<int64_t> shape, int64_t fan_in, torch::Generator& gen) {
    const double bound = 1.0 / std::sqrt(double(fan_in));
    std::string key = name;
    std::replace(key.begin(), key.end(), '.', '_');  // register_parameter refuses dots
    return register_parameter(key, torch::empty(shape).uniform_(-bound, bound, gen));
  }
};
TORCH_MODULE(InverseDynamicsNet);

torch::Tensor PredictAll(InverseDynamicsNet& net, const Frames& x_t, const Frames& x_t1) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> parts;
  for (int64_t s = 0; s < x_t.size(0); s += 256) {
    const int64_t n = std::min<int64_t>(256, x_t.size(0) - s);
    parts.push_back(net->forward(x_t.Slice(s, n), x_t1.Slice(s, n)));
  }
  return torch::cat(parts);
}

// Each dimension's error over its variance in the action's own units (a constant dimension: 0, as
// the probe's), and the total squared error over the total variance (the linear probe's NMSE).
struct Scored {
  std::vector<double> per_dim;
  double total = 0;
};
Scored ScorePredictions(const torch::Tensor& pred, const torch::Tensor& truth) {
  const auto err = (pred - truth).to(torch::kDouble).pow(2).mean(0);     // [A]
  const auto var = truth.to(torch::kDouble).var(0, /*unbiased=*/false);  // [A]
  Scored s;
  for (int64_t k = 0; k < var.size(0); ++k) {
    const double v = var[k].item<double>();
    s.per_dim.push_back(v > 0 ? err[k].item<double>() / v : 0.0);
  }
  const double all = var.sum().item<double>();
  s.total = all > 0 ? err.sum().item<double>() / all : 0.0;
  return s;
}

// The pairs `ids` of a store as tensors, read in chunks; the frames coded as their pixels.
struct Pairs {
  Frames x_t, x_t1;
  torch::Tensor a, episode;  // episode: [n] long, the store's episode of each pair
};
Pairs ReadPairs(const data::EpisodeStore& store, const data::PairIndex& index, const pb::DataConfig& data,
                const std::vector<uint64_t>& ids, const std::string& what) {
  const auto n = int64_t(ids.size());
  const auto table = PixelTable(data.normalize());
  FrameColumn x_t(n, table), x_t1(n, table);
  auto a = torch::empty({n, int64_t(store.action_dim())});
  std::vector<int64_t> episode;
  for (const uint64_t id : ids) episode.push_back(index.At(id).episode);
  data::Batch b;
  Progress progress("inverse dynamics: reading " + what, double(n), "pairs");
  for (size_t s = 0; s < ids.size(); s += 256) {
    std::vector<uint64_t> part(ids.begin() + long(s), ids.begin() + long(std::min(ids.size(), s + 256)));
    data::FillPairs(store, index, data, part, &b);
    const int64_t B = b.size, at = int64_t(s);
    x_t.Put(at, torch::from_blob(b.x_t.data(), {B, 3, b.height, b.width}, torch::kFloat));
    x_t1.Put(at, torch::from_blob(b.x_t1.data(), {B, 3, b.height, b.width}, torch::kFloat));
    a.narrow(0, at, B).copy_(torch::from_blob(b.net_action.data(), {B, a.size(1)}, torch::kFloat));
    progress.Update(double(s + part.size()));
  }
  if (!x_t.coded() || !x_t1.coded())
    spdlog::warn("inverse dynamics: {} are not 8-bit pixels in the loader's normalisation; kept as floats", what);
  return {x_t.Take(), x_t1.Take(), a, torch::tensor(episode, torch::kLong)};
}

// The first `count` pairs of a seeded shuffle of every pair of the store.
std::vector<uint64_t> ShuffledPairs(uint64_t n, int count, uint64_t seed) {
  std::vector<uint64_t> ids(n);
  std::iota(ids.begin(), ids.end(), 0);
  std::mt19937_64 rng(seed);
  std::shuffle(ids.begin(), ids.end(), rng);
  ids.resize(std::min<size_t>(ids.size(), size_t(count)));
  return ids;
}

}  // namespace

InverseDynamicsFit FitInverseDynamics(const Frames& x_t, const Frames& x_t1, const torch::Tensor& a,
                                      const Frames& test_x_t, const Frames& test_x_t1,
                                      const torch::Tensor& test_a, const pb::InverseDynamicsConfig& c, uint64_t seed,
                                      const ProgressFn& progress, const torch::Tensor& groups,
                                      const FitResume& resume) {
  const int64_t n = x_t.size(0), A = a.size(1);
  GDLAM_CHECK(n >= 10, "inverse dynamics: {} training pairs are too few (need at least 10)", n);
  GDLAM_CHECK(test_x_t.size(0) >= 2, "inverse dynamics: {} test pairs are too few (need at least 2)", test_x_t.size(0));
  GDLAM_CHECK(test_a.size(1) == A, "inverse dynamics: trained on {} action dimensions, tested on {}", A, test_a.size(1));
  torch::Generator gen = MakeGenerator(seed);
  // A tenth of the training pairs (at least one) for early stopping, the rest train; with
  // `groups`, a tenth of the groups, whole: neighbouring pairs of one episode are near copies,
  // and validating on them stops where the fit has learnt the episodes, not the motion.
  torch::Tensor train_idx, val_idx;
  if (groups.defined()) {
    GDLAM_CHECK(groups.numel() == n, "inverse dynamics: {} group labels for {} pairs", groups.numel(), n);
    const auto ids = std::get<0>(torch::unique_dim(groups.to(torch::kLong), 0, /*sorted=*/true));
    GDLAM_CHECK(ids.numel() >= 2, "inverse dynamics: the training pairs come from one episode; validation needs two");
    const auto order = ids.index_select(0, torch::randperm(ids.numel(), gen, torch::kLong));
    const auto held = torch::isin(groups.to(torch::kLong), order.narrow(0, 0, std::max<int64_t>(1, ids.numel() / 10)));
    val_idx = torch::nonzero(held).reshape({-1}), train_idx = torch::nonzero(~held).reshape({-1});
  } else {
    const auto perm = torch::randperm(n, gen, torch::kLong);
    const int64_t n_val = std::max<int64_t>(1, n / 10);
    train_idx = perm.narrow(0, 0, n - n_val), val_idx = perm.narrow(0, n - n_val, n_val);
  }
  const int64_t n_train = train_idx.numel();
  const auto mean = a.index_select(0, train_idx).mean(0);
  auto scale = a.index_select(0, train_idx).std(0, /*unbiased=*/false);
  scale = torch::where(scale > 1e-12, scale, torch::ones_like(scale));  // a constant dimension stays constant
  const auto target = (a - mean) / scale;

  InverseDynamicsNet net(c, x_t.size(2), x_t.size(3), A, gen);
  TrainOptions o;
  o.what = "inverse dynamics", o.steps = c.steps(), o.batch_size = c.batch_size(), o.eval_every = c.eval_every();
  o.patience = c.patience(), o.lr = c.lr(), o.cosine_lr = c.cosine_lr(), o.resume = resume;
  const auto val_xt = x_t.Select(val_idx), val_xt1 = x_t1.Select(val_idx);
  const auto val_y = target.index_select(0, val_idx);
  // Training pairs scored as the validation pairs are: the first of the training rows (a seeded
  // shuffle of the store's pairs), as many as validate, at most 4,096 (enough for a mean, and a
  // validation's cost at most doubled). Read only; the fit's numbers do not change.
  const auto seen_idx = train_idx.narrow(0, 0, std::min({n_train, val_idx.numel(), int64_t(4096)}));
  const auto seen_xt = x_t.Select(seen_idx), seen_xt1 = x_t1.Select(seen_idx);
  const auto seen_y = target.index_select(0, seen_idx);
  double seen_mse = std::nan("");
  o.progress = [&](int step, double val) {
    if (step % o.eval_every == 0 || step == o.steps)  // a validation step (TrainWithEarlyStopping)
      spdlog::info("inverse dynamics: step {}: training MSE {:.4f} ({} pairs), validation MSE {:.4f} ({} pairs)", step,
                   seen_mse, seen_idx.numel(), -val, val_idx.numel());
    if (progress) progress(step, val);
  };
  InverseDynamicsFit fit;
  fit.stats = TrainWithEarlyStopping(
      net->parameters(), n_train, o, gen,
      [&](const torch::Tensor& idx) {
        const auto rows = train_idx.index_select(0, idx);
        return (net->forward(x_t.Rows(rows), x_t1.Rows(rows)) - target.index_select(0, rows))
            .pow(2)
            .mean();
      },
      [&] {
        seen_mse = (PredictAll(net, seen_xt, seen_xt1) - seen_y).pow(2).mean().item<double>();
        return -(PredictAll(net, val_xt, val_xt1) - val_y).pow(2).mean().item<double>();
      });
  if (fit.stats.stopped) return fit;

  GDLAM_CHECK(test_a.to(torch::kDouble).var(0, /*unbiased=*/false).sum().item<double>() > 0,
              "inverse dynamics: the {} test actions are all equal; NMSE is undefined", test_a.size(0));
  auto score = [&](const Frames& xt, const Frames& xt1, const torch::Tensor& truth,
                   std::vector<double>* per_dim, double* total, torch::Tensor* kept = nullptr) {
    const auto pred = PredictAll(net, xt, xt1) * scale + mean;
    if (kept) *kept = pred;
    auto scored = ScorePredictions(pred, truth);
    *per_dim = std::move(scored.per_dim), *total = scored.total;
  };
  score(test_x_t, test_x_t1, test_a, &fit.nmse_per_dim, &fit.nmse, &fit.test_pred);
  score(seen_xt, seen_xt1, a.index_select(0, seen_idx), &fit.train_nmse_per_dim, &fit.train_nmse);
  fit.train_scored = seen_idx.numel();
  score(val_xt, val_xt1, a.index_select(0, val_idx), &fit.val_nmse_per_dim, &fit.val_nmse);
  fit.val_scored = val_idx.numel();
  for (const auto& p : net->named_parameters()) fit.weights.insert(p.key(), p.value().detach().clone());
  fit.mean = mean, fit.scale = scale;
  return fit;
}

struct SavedInverseDynamicsNet::Net {
  InverseDynamicsNet net = nullptr;
  torch::Tensor mean, scale;  // [A]: a prediction is the output * scale + mean
};

namespace {
constexpr const char* kNetFormat = "gdlam inverse-dynamics network 1";
}

void SavedInverseDynamicsNet::Save(const std::string& path, const pb::Config& cfg, const std::string& data,
                                   int64_t height, int64_t width, const InverseDynamicsFit& fit) {
  GDLAM_CHECK(!fit.weights.is_empty() && fit.mean.defined(), "--save-net {}: the fit has no network (it was stopped)",
              path);
  torch::serialize::OutputArchive ar;
  ar.write("format", c10::IValue(std::string(kNetFormat)));
  ar.write("config", c10::IValue(config::ToText(cfg))), ar.write("data", c10::IValue(data));
  ar.write("height", c10::IValue(height)), ar.write("width", c10::IValue(width));
  ar.write("mean", fit.mean), ar.write("scale", fit.scale);
  ar.write("count", c10::IValue(int64_t(fit.weights.size())));
  for (const auto& w : fit.weights) ar.write("weight_" + w.key(), w.value());
  std::ostringstream bytes;
  ar.save_to(bytes);
  WriteFileAtomic(path, bytes.str());
}

SavedInverseDynamicsNet SavedInverseDynamicsNet::Load(const std::string& path) {
  std::error_code ec;
  GDLAM_CHECK(std::filesystem::is_regular_file(path, ec), "--net {}: no such file", path);
  torch::serialize::InputArchive ar;
  SavedInverseDynamicsNet saved;
  auto net = std::make_shared<Net>();
  std::string text;
  int64_t count = 0;
  try {
    ar.load_from(path);
    c10::IValue v;
    GDLAM_CHECK(ar.try_read("format", v) && v.isString() && v.toStringRef() == kNetFormat,
                "--net {}: not a network saved by gdlam inverse-dynamics --save-net", path);
    ar.read("config", v), text = v.toStringRef();
    ar.read("data", v), saved.data_ = v.toStringRef();
    ar.read("height", v), saved.height_ = v.toInt();
    ar.read("width", v), saved.width_ = v.toInt();
    ar.read("count", v), count = v.toInt();
    ar.read("mean", net->mean), ar.read("scale", net->scale);
  } catch (const UserError&) {
    throw;
  } catch (const std::exception& e) {
    // LibTorch's message, without the backtrace it carries from its second line on.
    const std::string what = e.what();
    throw UserError(fmt::format("--net {}: not a network saved by --save-net, or damaged ({})", path,
                                what.substr(0, std::min<size_t>(what.find('\n'), 160))));
  }
  saved.cfg_ = config::LoadFromString(text, path + " (the saved fit's configuration)", {});
  GDLAM_CHECK(net->mean.dim() == 1 && net->scale.sizes() == net->mean.sizes() && net->mean.numel() > 0 &&
                  net->mean.scalar_type() == torch::kFloat && net->scale.scalar_type() == torch::kFloat,
              "--net {}: the saved standardisation is not one float per action dimension", path);
  const int64_t least = int64_t(1) << saved.cfg_.eval().inverse_dynamics().stages();
  GDLAM_CHECK(saved.height_ >= least && saved.width_ >= least, "--net {}: saved frames of {}x{} px, fewer than its "
              "network's {} stride-2 stages need", path, saved.height_, saved.width_, saved.cfg_.eval().inverse_dynamics().stages());
  torch::Generator gen = MakeGenerator(0);  // weights drawn only to be replaced
  net->net = InverseDynamicsNet(saved.cfg_.eval().inverse_dynamics(), saved.height_, saved.width_, net->mean.numel(),
                                gen);
  const auto params = net->net->named_parameters();
  GDLAM_CHECK(count == int64_t(params.size()), "--net {}: {} weight tensors saved, its configuration's network has {}",
              path, count, params.size());
  torch::NoGradGuard no_grad;
  for (const auto& p : params) {
    torch::Tensor t;
    try {
      ar.read("weight_" + p.key(), t);
    } catch (const std::exception&) {
      throw UserError(fmt::format("--net {}: no weight {}, which its configuration's network has", path, p.key()));
    }
    GDLAM_CHECK(t.sizes() == p.value().sizes() && t.scalar_type() == p.value().scalar_type(),
                "--net {}: weight {} has shape {} ({}), its configuration's network {} ({})", path, p.key(),
                fmt::join(t.sizes(), "x"), c10::toString(t.scalar_type()), fmt::join(p.value().sizes(), "x"),
                c10::toString(p.value().scalar_type()));
    p.value().copy_(t);
  }
  saved.net_ = net;
  return saved;
}

int64_t SavedInverseDynamicsNet::actions() const { return net_->mean.numel(); }

torch::Tensor SavedInverseDynamicsNet::Predict(const Frames& x_t, const Frames& x_t1) const {
  GDLAM_CHECK(x_t.size(2) == height_ && x_t.size(3) == width_,
              "inverse dynamics: {}x{} frames, but the saved network was trained on {}x{}", x_t.size(2), x_t.size(3),
              height_, width_);
  auto net = net_->net;  // a holder: the same module
  return PredictAll(net, x_t, x_t1) * net_->scale + net_->mean;
}

namespace {

std::vector<std::string> DimNames(int64_t A) {
  if (A == 7) return {"dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"};
  std::vector<std::string> dims;
  for (int64_t k = 0; k < A; ++k) dims.push_back("a" + std::to_string(k));
  return dims;
}

void PrintNmse(const std::vector<std::string>& dims, const std::string& what, double total,
               const std::vector<double>& per_dim) {
  std::printf("  %s %.3f; per dimension:", what.c_str(), total);
  for (size_t k = 0; k < dims.size(); ++k) std::printf(" %s %.3f", dims[k].c_str(), per_dim[k]);
  std::printf("\n");
}

// The held-out scoring's part of a report, printed and in j: the test NMSE per dimension and how
// far another draw of as many held-out episodes would move it (the episodes, not the pairs, are
// the independent draws): docs/results.md found a dimension 0.027 apart between a held-out set
// of 64 episodes and one of 512.
void ReportTest(nlohmann::json* j, const std::vector<std::string>& dims, const Scored& test, const torch::Tensor& pred,
                const Pairs& pairs, uint64_t seed) {
  constexpr int kBootstrapResamples = 1000;
  const auto spread = GroupBootstrapNmse(pred, pairs.a, pairs.episode, kBootstrapResamples, seed ^ 0x424f4f54ull);
  auto& r = *j;
  r["dims"] = dims, r["nmse_per_dim"] = test.per_dim, r["nmse"] = test.total;
  for (size_t k = 0; k < dims.size(); ++k) r["nmse_by_dim"][dims[k]] = test.per_dim[k];
  r["nmse_per_dim_se"] = spread.se_per_dim, r["nmse_se"] = spread.se;
  r["test_episodes"] = spread.groups, r["bootstrap_resamples"] = kBootstrapResamples;
  // The study's information tables read it in the linear probe's column (eval/study_tables.cpp).
  r["information"]["probe_nmse_id"] = test.total;
  PrintNmse(dims, "test NMSE", test.total, test.per_dim);
  PrintNmse(dims, fmt::format("its standard error over the {} test episodes ({} resamples)", spread.groups,
                              kBootstrapResamples),
            spread.se, spread.se_per_dim);
}

// A store made for a smaller fit (a study's data kept from before) would train on less than asked, silently.
void WarnIfFewer(const std::string& path, uint64_t have, int want, int stride, const char* field) {
  if (have < uint64_t(want))
    spdlog::warn("{}: {} pairs at stride {}, fewer than eval.inverse_dynamics.{} ({}): the fit uses all {}", path, have,
                 stride, field, want, have);
}

// The test pairs of a held-out store: a seeded shuffle of its own, so that another test set does not change the fit.
Pairs ReadTestPairs(const data::EpisodeStore& store, const data::PairIndex& index, const pb::Config& cfg) {
  return ReadPairs(store, index, cfg.data(),
                   ShuffledPairs(index.size(), cfg.eval().inverse_dynamics().test_pairs(), cfg.eval().seed() ^ 0x5445535421ull),
                   "test pairs");
}

// With --net, what may differ from the saved fit's configuration: which test pairs, and the threads.
std::string WithoutScoringChoices(pb::Config cfg) {
  cfg.mutable_eval()->clear_seed(), cfg.mutable_eval()->clear_threads();
  cfg.mutable_eval()->mutable_inverse_dynamics()->clear_test_pairs();
  return config::ToText(cfg);
}

// `--net`: a saved network scored on the held-out pairs, no fit.
int ScoreSavedNet(const InverseDynamicsArgs& args) {
  const auto t0 = std::chrono::steady_clock::now();
  GDLAM_CHECK(args.data.empty() && args.state.empty() && args.save_net.empty() && args.stop_at_step == 0 &&
                  args.config_path.empty(),
              "--net {}: scores a saved network, which carries its fit's configuration; --data, --state, --save-net, "
              "--stop-at-step and --config belong to a fit (--set may change the scoring)",
              args.net);
  const auto saved = SavedInverseDynamicsNet::Load(args.net);
  const pb::Config cfg =
      config::LoadFromString(config::ToText(saved.config()), args.net + " (the saved fit's configuration)", args.overrides);
  GDLAM_CHECK(WithoutScoringChoices(cfg) == WithoutScoringChoices(saved.config()),
              "--net {}: --set may change only eval.seed, eval.threads and eval.inverse_dynamics.test_pairs: the network "
              "and how its pairs are made (stride, image size, normalisation) are the fit's",
              args.net);
  torch::set_num_threads(ChooseThreads(cfg.eval().threads(), 1).threads);
  const auto store = data::EpisodeStore::Open(args.held_out);
  GDLAM_CHECK(int64_t(store->action_dim()) == saved.actions(),
              "--held-out {}: {} action dimension(s), but the network of --net {} predicts {}", args.held_out,
              store->action_dim(), args.net, saved.actions());
  const int stride = cfg.data().stride();
  const data::PairIndex index(*store, stride);
  WarnIfFewer(args.held_out, index.size(), cfg.eval().inverse_dynamics().test_pairs(), stride, "test_pairs");
  const auto test = ReadTestPairs(*store, index, cfg);
  GDLAM_CHECK(test.a.to(torch::kDouble).var(0, /*unbiased=*/false).sum().item<double>() > 0,
              "--held-out {}: the {} test actions are all equal; NMSE is undefined", args.held_out, test.a.size(0));
  GDLAM_CHECK(test.x_t.size(2) == saved.height() && test.x_t.size(3) == saved.width(),
              "--held-out {}: {}x{} frames, but the network of --net {} was trained on {}x{}", args.held_out,
              test.x_t.size(2), test.x_t.size(3), args.net, saved.height(), saved.width());
  const auto pred = saved.Predict(test.x_t, test.x_t1);
  const auto dims = DimNames(saved.actions());
  nlohmann::json j;
  j["model_name"] = "supervised ceiling";
  j["net"] = args.net, j["data"] = saved.trained_on(), j["held_out"] = args.held_out;
  j["stride"] = stride, j["image_size"] = cfg.data().image_size(), j["test_pairs"] = test.x_t.size(0);
  std::printf("inverse dynamics (supervised ceiling): the network of %s, %lld test pairs of %s\n", args.net.c_str(),
              (long long)test.x_t.size(0), args.held_out.c_str());
  ReportTest(&j, dims, ScorePredictions(pred, test.a), pred, test, cfg.eval().seed());
  j["seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // The network's configuration is the fit's; what --set changed is the scoring's (which test pairs, the threads).
  j["config"] = config::ToText(saved.config());
  j["scoring_set"] = args.overrides, j["test_seed"] = cfg.eval().seed();
  if (!args.out.empty()) WriteFileAtomic(args.out, j.dump(2) + "\n");
  return 0;
}

}  // namespace

int RunInverseDynamics(const InverseDynamicsArgs& args) {
  if (!args.net.empty()) return ScoreSavedNet(args);
  const auto t0 = std::chrono::steady_clock::now();
  if (!args.save_net.empty()) {  // before hours of fitting, not after
    const auto dir = std::filesystem::absolute(args.save_net).parent_path();
    std::error_code ec;
    GDLAM_CHECK(std::filesystem::is_directory(dir, ec), "--save-net {}: no directory {}", args.save_net, dir.string());
  }
  const pb::Config cfg = args.config_path.empty() ? config::LoadFromString("", "(defaults)", args.overrides)
                                                  : config::Load(args.config_path, args.overrides);
  const auto& c = cfg.eval().inverse_dynamics();
  const int threads = ChooseThreads(cfg.eval().threads(), 1).threads;
  torch::set_num_threads(threads);
  const auto train_store = data::EpisodeStore::Open(args.data);
  const auto test_store = data::EpisodeStore::Open(args.held_out);
  GDLAM_CHECK(train_store->action_dim() > 0, "--data {}: the dataset has no actions; the supervised ceiling needs them",
              args.data);
  GDLAM_CHECK(test_store->action_dim() == train_store->action_dim(),
              "--held-out {}: {} action dimension(s), but --data {} has {}", args.held_out, test_store->action_dim(),
              args.data, train_store->action_dim());
  const int stride = cfg.data().stride();
  const data::PairIndex train_index(*train_store, stride), test_index(*test_store, stride);
  GDLAM_CHECK(args.stop_at_step == 0 || !args.state.empty(), "--stop-at-step {} needs --state: where the fit is kept",
              args.stop_at_step);
  const uint64_t seed = cfg.eval().seed();
  WarnIfFewer(args.data, train_index.size(), c.train_pairs(), stride, "train_pairs");
  WarnIfFewer(args.held_out, test_index.size(), c.test_pairs(), stride, "test_pairs");
  const auto train = ReadPairs(*train_store, train_index, cfg.data(),
                               ShuffledPairs(train_index.size(), c.train_pairs(), seed), "training pairs");
  const auto test = ReadTestPairs(*test_store, test_index, cfg);
  // The state file resumes only the same fit: the same configuration (seed and sizes included),
  // the same pairs (their bytes' CRC: a store made again under the same path is another fit) and
  // the same thread count (another one changes the last bits of the sums).
  uint32_t crc = 0;
  auto add = [&crc](const torch::Tensor& t) {
    const auto bytes = t.contiguous();
    crc = Crc32c(bytes.data_ptr(), size_t(bytes.numel()) * bytes.element_size(), crc);
  };
  auto add_frames = [&add](const Frames& f) {  // the floats, as stored before frames were coded
    for (int64_t s = 0; s < f.size(0); s += 256) add(f.Slice(s, std::min<int64_t>(256, f.size(0) - s)));
  };
  add_frames(train.x_t), add_frames(train.x_t1), add(train.a), add(train.episode);
  add_frames(test.x_t), add_frames(test.x_t1), add(test.a);
  const FitResume resume{args.state,
                         fmt::format("{}\ndata: {}\nheld-out: {}\npairs crc32c: {:08x}\nthreads: {}", config::ToText(cfg),
                                     args.data, args.held_out, crc, threads),
                         args.stop_at_step};
  auto progress = std::make_shared<Progress>("inverse dynamics", c.steps(), "steps (at most)");
  const auto fit = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, seed,
                                      [progress](int step, double val) {
                                        progress->Update(step, std::isnan(val) ? "" : fmt::format("validation MSE {:.4f}", -val));
                                      },
                                      train.episode, resume);
  progress.reset();
  if (fit.stats.resumed_at > 0)
    std::printf("inverse dynamics: resumed after step %d from %s\n", fit.stats.resumed_at, args.state.c_str());
  if (fit.stats.stopped) {
    std::printf("inverse dynamics: stopped after step %d; its state is in %s (run again with --state %s to go on)%s\n",
                fit.stats.steps, args.state.c_str(), args.state.c_str(),
                args.save_net.empty() ? "" : "; the network is saved when the fit ends");
    return 0;
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto dims = DimNames(train_store->action_dim());
  nlohmann::json j;
  j["model_name"] = "supervised ceiling";
  j["data"] = args.data, j["held_out"] = args.held_out;
  j["stride"] = stride, j["image_size"] = cfg.data().image_size();
  j["train_pairs"] = train.x_t.size(0), j["test_pairs"] = test.x_t.size(0);
  j["train_nmse_per_dim"] = fit.train_nmse_per_dim, j["train_nmse"] = fit.train_nmse;
  j["train_scored_pairs"] = fit.train_scored;
  j["validation_nmse_per_dim"] = fit.val_nmse_per_dim, j["validation_nmse"] = fit.val_nmse;
  j["validation_pairs"] = fit.val_scored;
  j["steps"] = fit.stats.steps, j["best_step"] = fit.stats.best_step, j["seconds"] = seconds;
  j["resumed_after_step"] = fit.stats.resumed_at;  // 0: one uninterrupted fit (the numbers are the same either way)
  j["config"] = config::ToText(cfg);
  std::printf("inverse dynamics (supervised ceiling): %lld training pairs of %s, %lld test pairs of %s, %d steps "
              "(best %d), %.1f s\n", (long long)train.x_t.size(0), args.data.c_str(), (long long)test.x_t.size(0),
              args.held_out.c_str(), fit.stats.steps, fit.stats.best_step, seconds);
  ReportTest(&j, dims, Scored{fit.nmse_per_dim, fit.nmse}, fit.test_pred, test, seed);
  PrintNmse(dims, fmt::format("training pairs' ({}) NMSE", fit.train_scored), fit.train_nmse, fit.train_nmse_per_dim);
  PrintNmse(dims, fmt::format("validation pairs' ({}) NMSE", fit.val_scored), fit.val_nmse, fit.val_nmse_per_dim);
  // The network before the report, and the state removed last: a failed write leaves the fit to resume.
  if (!args.save_net.empty()) {
    SavedInverseDynamicsNet::Save(args.save_net, cfg, args.data, train.x_t.size(2), train.x_t.size(3), fit);
    std::printf("inverse dynamics: the network is in %s (score other held-out pairs with --net %s)\n",
                args.save_net.c_str(), args.save_net.c_str());
  }
  if (!args.out.empty()) WriteFileAtomic(args.out, j.dump(2) + "\n");
  if (!args.state.empty()) std::filesystem::remove(args.state);  // done: nothing left to resume
  return 0;
}

}  // namespace gdlam::eval
