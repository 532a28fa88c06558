// What the trainable estimators (MINE, Barber-Agakov: Appendix B; Cross-R^2: Appendix H) return
// and how they report progress. Kept apart from eval/mlp_regressor.h so that the estimators'
// public headers need neither LibTorch nor each other.
#pragma once

#include <functional>

namespace gdlam::eval {

/// Called after every training step with the step and the latest validation value (bits for
/// MINE and BA, R^2 for Cross-R^2; NaN before the first validation), so long estimators can show
/// progress.
using ProgressFn = std::function<void(int step, double val)>;

/// One run of a trainable estimator.
struct NeuralEstimate {
  double value = 0;     // on the test split: bits (MINE, BA) or the clipped Cross-R^2
  double best_val = 0;  // the validation value of the weights kept by early stopping (same unit)
  int steps = 0;        // training steps run (Cross-R^2: summed over groups)
  double seconds = 0;   // wall time of the whole call
};

}  // namespace gdlam::eval
