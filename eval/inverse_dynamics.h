// The supervised ceiling of the information tables (`gdlam inverse-dynamics`): a small CoordConv CNN
// trained on pairs (x_t, x_{t+k}) with their true net relative actions (Appendix B's target),
// scored on the pairs of held-out episodes. Its NMSE per action dimension says how much of the
// action the frames show at all: what no latent action model's probe can beat, and what a world
// must reach before a code can be blamed for missing a dimension. Not one of the paper's metrics.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "eval/mlp_regressor.h"    // TrainStats, FitResume
#include "eval/neural_estimate.h"  // ProgressFn
#include "proto/config.pb.h"       // pb::InverseDynamicsConfig

namespace gdlam::eval {

struct InverseDynamicsFit {
  std::vector<double> nmse_per_dim;  // [A] test MSE of dimension k over the test split's variance of k
  double nmse = 0;                   // total squared error over total variance (the linear probe's NMSE)
  // The same two on training pairs (as many as validate, 4,096 at most): beside the test's, whether the
  // fit is short of data (train far below test) or of learning (the two alike).
  std::vector<double> train_nmse_per_dim;
  double train_nmse = 0;
  int64_t train_scored = 0;  // how many training pairs those two are over
  // The same on the validation pairs (unseen episodes of the training data, when grouped): beside
  // the test's, whether a dimension's gap comes from the held-out set or from any unseen episode.
  std::vector<double> val_nmse_per_dim;
  double val_nmse = 0;
  int64_t val_scored = 0;
  torch::Tensor test_pred;           // [n_test, A] float: the predictions the test NMSE is of, in the action's units
  TrainStats stats;                  // early stopping on a tenth of the training pairs (or episodes)
  // The network those NMSEs are of (the best validation's weights, by name) and the standardisation
  // of its targets (a prediction in the action's units is its output * scale + mean, [A] each):
  // what SavedInverseDynamicsNet keeps. Empty for a stopped fit.
  torch::OrderedDict<std::string, torch::Tensor> weights;
  torch::Tensor mean, scale;
};

/// Frames [n, 3, H, W] in the loader's normalisation: floats as given, or (Coded) each value as
/// its 8-bit pixel, an index into its channel's 256 floats: a quarter of the memory, and the same
/// floats back, so a fit computes the same numbers either way.
class Frames {
 public:
  Frames(torch::Tensor floats);  // NOLINT(google-explicit-constructor): a float tensor is kept as it is
  /// codes: uint8 [n, 3, H, W]; table: float [3, 256], channel c's value of pixel p at [c][p].
  static Frames Coded(torch::Tensor codes, torch::Tensor table);
  int64_t size(int64_t dim) const { return data_.size(dim); }
  torch::Tensor Rows(const torch::Tensor& idx) const;     // float [idx.numel(), 3, H, W]
  torch::Tensor Slice(int64_t start, int64_t n) const;    // float, rows start .. start + n - 1
  Frames Select(const torch::Tensor& idx) const;          // those rows, kept as they are stored
  bool coded() const { return table_.defined(); }

 private:
  Frames() = default;
  torch::Tensor Decode(const torch::Tensor& codes) const;
  torch::Tensor data_, table_;  // data_: floats, or codes with table_
};

/// n frames read in chunks into one tensor sized once (a list of chunks and their cat would hold
/// them twice): codes while every chunk is its pixels in `table` (as PixelTable writes it), floats
/// from the first chunk that is not, the rows before it decoded.
class FrameColumn {
 public:
  FrameColumn(int64_t n, torch::Tensor table);
  void Put(int64_t at, const torch::Tensor& x);  // float [B, 3, H, W], rows at .. at + B - 1
  bool coded() const { return coded_; }
  Frames Take();  // the n rows (each Put once); the column is empty after

 private:
  int64_t n_, filled_ = 0;  // filled_: one past the last row Put
  torch::Tensor table_, data_;
  bool coded_ = true;
};

/// Channel c's float of 8-bit pixel p in the loader's normalisation, [3, 256].
torch::Tensor PixelTable(pb::DataConfig::Normalize normalize);

/// Trains on (x_t, x_t1) [n, 3, H, W] (the loader's normalisation) with actions a [n, A], and
/// scores the test pairs. `groups` [n] (optional): each pair's episode; validation then holds
/// out a tenth of the episodes, whole, instead of a tenth of the pairs. Weights, the validation
/// slice and the minibatch order come from `seed`; the global torch generator is not used.
/// `resume` (optional): the training loop's state file; a fit stopped at resume.stop_at_step
/// returns stats.stopped and no NMSE.
InverseDynamicsFit FitInverseDynamics(const Frames& x_t, const Frames& x_t1, const torch::Tensor& a,
                                      const Frames& test_x_t, const Frames& test_x_t1,
                                      const torch::Tensor& test_a, const pb::InverseDynamicsConfig& c, uint64_t seed,
                                      const ProgressFn& progress = {}, const torch::Tensor& groups = {},
                                      const FitResume& resume = {});

/// The spread of an NMSE over the held-out episodes: `resamples` draws of the groups (episodes)
/// with replacement, each draw's pairs scored as the whole set is (each dimension's MSE over its
/// variance in the draw; 0 where that variance is 0; overall: summed over summed), and the
/// standard deviation of the draws' values. Pairs of one episode are not independent, so the
/// groups, not the pairs, are drawn. pred, truth [n, A]; groups [n] long; draws from `seed`.
struct NmseSpread {
  std::vector<double> se_per_dim;  // [A]
  double se = 0;                   // of the overall NMSE
  int64_t groups = 0;              // distinct groups drawn from
};
NmseSpread GroupBootstrapNmse(const torch::Tensor& pred, const torch::Tensor& truth, const torch::Tensor& groups,
                              int resamples, uint64_t seed);

/// For points k0 and k1 [B, C, 2] (channel c's point in two frames), every segment between two of
/// them (i < j, row-major): the sine of the angle it turns through, then the log of its length's
/// ratio, [B, C (C - 1)]. A rigid part turned by t and scaled by r gives sin t and log r for every
/// segment on it, wherever it is and however it moved.
torch::Tensor SegmentMotion(const torch::Tensor& k0, const torch::Tensor& k1);

/// A fitted network kept in a file (`gdlam inverse-dynamics --save-net`), so that other held-out
/// pairs can be scored without a refit (`--net`): a fit of the study's ceiling takes hours.
class SavedInverseDynamicsNet {
 public:
  /// Writes, atomically, the fit's network with what scoring needs: `cfg`, the fit's whole
  /// configuration (the network's shape; the stride, image size and normalisation its pairs were
  /// made with), the frame size, the targets' standardisation and the weights.
  /// `data`: the training store's path, kept to say where the network comes from.
  static void Save(const std::string& path, const pb::Config& cfg, const std::string& data, int64_t height,
                   int64_t width, const InverseDynamicsFit& fit);
  /// Reads one; a file that is not one, or whose weights do not fit the network its configuration
  /// describes, is a UserError naming it.
  static SavedInverseDynamicsNet Load(const std::string& path);

  const pb::Config& config() const { return cfg_; }
  const std::string& trained_on() const { return data_; }
  int64_t height() const { return height_; }
  int64_t width() const { return width_; }
  int64_t actions() const;
  /// The predictions [n, A] for pairs of the loader's frames, in the action's units: the numbers
  /// the fit's own scoring computed for the same pairs (on as many threads).
  torch::Tensor Predict(const Frames& x_t, const Frames& x_t1) const;

 private:
  SavedInverseDynamicsNet() = default;  // made by Load only
  struct Net;  // the network and its standardisation (eval/inverse_dynamics.cpp)
  pb::Config cfg_;
  std::string data_;
  int64_t height_ = 0, width_ = 0;
  std::shared_ptr<const Net> net_;
};

struct InverseDynamicsArgs {
  std::string data, held_out;  // training and held-out episode stores (with actions)
  std::string config_path;     // data.* (image size, stride, normalisation) and eval.inverse_dynamics
  std::vector<std::string> overrides;
  std::string out;             // JSON report (optional)
  std::string state;           // the fit's state file (optional): resumed from when it exists
  int stop_at_step = 0;        // > 0: stop after this step, the state written, no report
  std::string save_net;        // the fitted network is also written here (optional)
  // A saved network to score on held_out instead of a fit (data, state and config_path then unset;
  // overrides may change the test pairs' count and seed, and the threads, not the network or the
  // pairs' stride, size or normalisation).
  std::string net;
};

/// `gdlam inverse-dynamics`: prints the table, writes `out` when given; returns the exit code.
int RunInverseDynamics(const InverseDynamicsArgs& args);

}  // namespace gdlam::eval
