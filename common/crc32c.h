// CRC-32C (Castagnoli), used by checkpoint manifests and TFRecord framing (common/tfrecord.h).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

namespace gdlam {

/// CRC-32C of `n` bytes, continuing from `crc` (0 to start).
uint32_t Crc32c(const void* data, size_t n, uint32_t crc = 0);

/// CRC-32C of a whole file; UserError naming the file when it cannot be read.
uint32_t Crc32cOfFile(const std::string& path, uint64_t* bytes = nullptr);

}  // namespace gdlam
