// MINE (Appendix B (ii)): a critic T(z, a), an MLP on concat(z, a), trained to maximise the
// Donsker-Varadhan lower bound  I(Z;A) >= E_p(z,a)[T] - log E_p(z)p(a)[e^T],  with
// product-of-marginals samples drawn by permuting the actions inside each minibatch and the
// log-partition term averaged over `permutations` independent permutations. Trained on the
// train split, early-stopped on the validation-split bound, reported on the test split in bits.
#pragma once

#include <cstdint>

#include "eval/neural_estimate.h"  // NeuralEstimate, ProgressFn
#include "eval/split.h"            // Matrix
#include "proto/config.pb.h"       // pb::NeuralMiConfig

namespace gdlam::eval {

/// MINE's test-split DV bound in bits. z: [N, dz] codes, a: [N, da] actions (row i pairs with
/// row i). The rows are split train / validation / test by the fractions with `seed`, which
/// also seeds the critic's weights, minibatches and permutations. value and best_val are bits.
/// UserError (naming MINE) on mismatched, non-finite or too few rows, or a diverging loss.
NeuralEstimate Mine(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg, double train_fraction,
                    double val_fraction, uint64_t seed, const ProgressFn& progress = {});

/// The negative control of Appendix B: Mine() on (z, a) with the pairing of every split shuffled
/// by a seeded permutation of a's rows (a fresh critic is trained on the shuffled pairs). Should
/// collapse toward 0 bits.
NeuralEstimate MineShuffled(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg, double train_fraction,
                            double val_fraction, uint64_t seed, const ProgressFn& progress = {});

}  // namespace gdlam::eval
