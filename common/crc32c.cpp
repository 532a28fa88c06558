#include "common/crc32c.h"

#include <array>
#include <fstream>
#include <vector>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam {

namespace {
// Slicing-by-8 tables for the reflected Castagnoli polynomial 0x82F63B78.
std::array<std::array<uint32_t, 256>, 8> MakeTables() {
  std::array<std::array<uint32_t, 256>, 8> t{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0x82F63B78u & (0u - (c & 1u)));
    t[0][i] = c;
  }
  for (uint32_t i = 0; i < 256; ++i)
    for (int s = 1; s < 8; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xff];
  return t;
}
const auto kTables = MakeTables();
}  // namespace

uint32_t Crc32c(const void* data, size_t n, uint32_t crc) {
  const auto* p = static_cast<const uint8_t*>(data);
  uint32_t c = ~crc;
  while (n >= 8) {
    const uint32_t lo = c ^ (uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24);
    c = kTables[7][lo & 0xff] ^ kTables[6][(lo >> 8) & 0xff] ^ kTables[5][(lo >> 16) & 0xff] ^ kTables[4][lo >> 24] ^
        kTables[3][p[4]] ^ kTables[2][p[5]] ^ kTables[1][p[6]] ^ kTables[0][p[7]];
    p += 8;
    n -= 8;
  }
  while (n--) c = (c >> 8) ^ kTables[0][(c ^ *p++) & 0xff];
  return ~c;
}

uint32_t Crc32cOfFile(const std::string& path, uint64_t* bytes) {
  std::ifstream in(path, std::ios::binary);
  GDLAM_CHECK(in.good(), "{}: cannot open to checksum", path);
  std::vector<char> buf(1 << 20);
  uint32_t crc = 0;
  uint64_t total = 0;
  while (in) {
    in.read(buf.data(), std::streamsize(buf.size()));
    const auto got = size_t(in.gcount());
    crc = Crc32c(buf.data(), got, crc);
    total += got;
  }
  GDLAM_CHECK(!in.bad(), "{}: read error while checksumming", path);
  if (bytes) *bytes = total;
  return crc;
}

}  // namespace gdlam
