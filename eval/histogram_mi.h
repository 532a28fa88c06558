// Histogram (plug-in) mutual information between code units and factors: the m_ik = I(z_i; f_k)
// of Appendix A (Modularity, MIG: "20 equal-frequency bins per continuous variable") and the
// quantised-code entropy H(Z) of Appendix B ("Estimator protocol and sanity checks").
// Internally in nats, no bias correction (the plug-in estimate is biased up by about
// (B_a - 1)(B_b - 1) / 2N nats; both metrics compare MI values of the same bias, so none is removed).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "eval/split.h"  // Matrix

namespace gdlam::eval {

/// Labels [N] of x [N]. More than `bins` distinct values: equal-frequency bins by rank,
/// label = floor(rank * bins / N), where tied values all take the rank of the first of them in
/// sorted order (so equal values share a bin; a large tie can make a bin bigger than N / bins).
/// At most `bins` distinct values: categorical, label = index of the value among the sorted
/// distinct values. Labels lie in [0, bins).
std::vector<int> Discretize(const Eigen::VectorXd& x, int bins = 20);

/// Plug-in Shannon entropy of a labelling [N], in nats (labels may be any integers).
double Entropy(const std::vector<int>& labels);

/// Plug-in mutual information of two labellings [N], in nats.
double MutualInformation(const std::vector<int>& a, const std::vector<int>& b);

/// m [C, K] with m_ik = I(Discretize(z_i); Discretize(f_k)) in nats; codes [N, C], factors [N, K].
Matrix MutualInformationMatrix(const Matrix& codes, const Matrix& factors, int bins = 20);

/// H(Discretize(f_k)) [K] in nats: the MIG normaliser (Appendix A).
Eigen::VectorXd FactorEntropies(const Matrix& factors, int bins = 20);

/// Appendix B: "empirical Shannon entropy of the quantized codes".
struct CodeEntropyResult {
  Eigen::VectorXd per_unit_bits;  // [C] entropy of each quantised unit
  double mean_unit_bits = 0;      // mean of per_unit_bits
  double joint_bits = 0;          // entropy of the quantised code vectors
  double joint_cap_bits = 0;      // log2 N: the most joint_bits can be with N samples
  int distinct_codes = 0;         // distinct quantised code vectors
};

/// Quantises each unit of codes [N, C] into `bins` EQUAL-WIDTH bins over its own [min, max]
/// (equal-frequency bins would give every unit log2(bins) bits by construction); a constant unit
/// is one bin. Plug-in entropies in bits.
CodeEntropyResult CodeEntropy(const Matrix& codes, int bins = 20);

}  // namespace gdlam::eval
