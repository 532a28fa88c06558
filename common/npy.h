// NumPy .npy files (format versions 1-3, C order, little-endian): per-episode action files for
// ingest, token dumps of `gdlam tokenize`. Small and worth owning, like the safetensors reader.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace gdlam {

/// A 1-D or 2-D (or higher) numeric array read from .npy and converted to float32.
struct NpyArray {
  std::vector<int64_t> shape;  // [dim]
  std::vector<float> data;     // row-major, product(shape) values
};

/// Reads `path`; supports dtypes f4, f8, i1/i2/i4/i8, u1/u2/u4/u8, b1. Any damage, a big-endian
/// or Fortran-order array, or an unsupported dtype is a UserError naming the file.
NpyArray ReadNpy(const std::string& path);

/// Writes a float32 array atomically (temporary name, fsync, rename).
void WriteNpy(const std::string& path, const std::vector<int64_t>& shape, const float* data);

}  // namespace gdlam
