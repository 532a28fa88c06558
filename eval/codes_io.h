// Reading the evaluation inputs (codes [N, C], factors / actions [N, K]) from HDF5, .npy or CSV,
// parsing the group partition of a code (Appendix A: "for GDLAM we use the model's own four
// groups as the partition"), and writing report matrices as .npy.
#pragma once

#include <string>
#include <vector>

#include "eval/split.h"  // Matrix

namespace gdlam::eval {

/// Reads a numeric 2-D array as [N, C] doubles. By extension: .h5/.hdf5 (dataset `hdf5_key`; an
/// empty key picks the only 2-D dataset at the root), .npy (1-D becomes [N, 1]), anything else a
/// headerless comma-separated file. Every problem (missing key, ragged row, bad cell, NaN or Inf,
/// no rows) is a UserError that starts with `what` and the path and names the line/row/column.
Matrix ReadMatrix(const std::string& path, const std::string& hdf5_key, const std::string& what);

/// Group sizes from "32,32,32,32"; each must be a positive integer and they must sum to
/// `total_units` (the code width C). An empty spec is one group of all units.
std::vector<int> ParseGroups(const std::string& spec, int total_units);

/// Writes m [rows, cols] as a float32 .npy (atomically, via WriteNpy).
void WriteMatrixNpy(const std::string& path, const Matrix& m);

}  // namespace gdlam::eval
