// Barber-Agakov (Appendix B (iii)): I(Z;A) = H(A) - H(A|Z) >= H(A) + E_p(z,a)[log q_phi(a|z)] with
// the decoder q_phi(a|z) = N(a; mu_phi(z), diag(sigma^2)), an MLP mean and a learned global
// scale (one sigma per action dimension, shared over samples), fitted by maximum likelihood.
// H(A) is approximated with a full-covariance Gaussian q(a) fitted to the train actions; the
// plug-in estimate on the test split is (E[log q_phi(a|z)] - E[log q(a)]) / ln 2 bits.
#pragma once

#include <cstdint>

#include "eval/neural_estimate.h"  // NeuralEstimate, ProgressFn
#include "eval/split.h"            // Matrix
#include "proto/config.pb.h"       // pb::NeuralMiConfig

namespace gdlam::eval {

/// BA's test-split estimate in bits. z: [N, dz] codes, a: [N, da] actions (row i pairs with row
/// i). Split, seeding and errors as Mine(); cfg.lr is used as given (the paper's BA rate is
/// 5e-5, the caller sets it). value and best_val are bits. Action columns constant on the train
/// split carry no information and are left out (logged once per call).
NeuralEstimate BarberAgakov(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg, double train_fraction,
                            double val_fraction, uint64_t seed, const ProgressFn& progress = {});

/// The negative control of Appendix B: BarberAgakov() with the (z, a) pairing of every split
/// shuffled by a seeded permutation of a's rows. Should collapse toward 0 bits.
NeuralEstimate BarberAgakovShuffled(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg,
                                    double train_fraction, double val_fraction, uint64_t seed,
                                    const ProgressFn& progress = {});

}  // namespace gdlam::eval
