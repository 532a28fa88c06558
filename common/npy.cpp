#include "common/npy.h"

#include <cstring>
#include <fstream>
#include <iterator>
#include <regex>

#include "common/atomic_file.h"  // WriteFileAtomic
#include "common/error.h"        // GDLAM_CHECK

namespace gdlam {

namespace {

constexpr char kMagic[] = "\x93NUMPY";

template <typename T>
void Convert(const char* src, size_t n, float* dst) {
  for (size_t i = 0; i < n; ++i) {
    T v;
    std::memcpy(&v, src + i * sizeof(T), sizeof(T));
    dst[i] = static_cast<float>(v);
  }
}

}  // namespace

NpyArray ReadNpy(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  GDLAM_CHECK(in.good(), "{}: cannot open .npy file", path);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  GDLAM_CHECK(bytes.size() >= 10 && bytes.compare(0, 6, kMagic, 6) == 0, "{}: not a .npy file (bad magic)", path);
  const int major = static_cast<unsigned char>(bytes[6]);
  GDLAM_CHECK(major >= 1 && major <= 3, "{}: unsupported .npy format version {}", path, major);
  size_t header_len = 0, offset = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(bytes[8]) | (static_cast<unsigned char>(bytes[9]) << 8);
    offset = 10;
  } else {
    GDLAM_CHECK(bytes.size() >= 12, "{}: truncated .npy header", path);
    for (int i = 0; i < 4; ++i) header_len |= static_cast<size_t>(static_cast<unsigned char>(bytes[8 + i])) << (8 * i);
    offset = 12;
  }
  GDLAM_CHECK(header_len <= bytes.size() - offset, "{}: .npy header length {} exceeds the file ({} bytes)", path,
              header_len, bytes.size());
  const std::string header = bytes.substr(offset, header_len);
  offset += header_len;

  std::smatch m;
  GDLAM_CHECK(std::regex_search(header, m, std::regex("'descr'\\s*:\\s*'([<>|=])([a-z])(\\d+)'")),
              "{}: .npy header has no 'descr'", path);
  const char order = m[1].str()[0];
  const char kind = m[2].str()[0];
  const int width = std::stoi(m[3].str());
  GDLAM_CHECK(order != '>', "{}: big-endian .npy arrays are not supported", path);
  GDLAM_CHECK(!std::regex_search(header, std::regex("'fortran_order'\\s*:\\s*True")),
              "{}: Fortran-order .npy arrays are not supported (save with np.ascontiguousarray)", path);
  GDLAM_CHECK(std::regex_search(header, m, std::regex("'shape'\\s*:\\s*\\(([^)]*)\\)")), "{}: .npy header has no 'shape'",
              path);
  NpyArray out;
  const std::string dims = m[1].str();
  size_t count = 1;
  static const std::regex kNumber("\\d+");
  for (std::sregex_iterator it(dims.begin(), dims.end(), kNumber), end; it != end; ++it) {
    const int64_t d = std::stoll(it->str());
    out.shape.push_back(d);
    GDLAM_CHECK(d == 0 || count <= (size_t(1) << 40) / static_cast<size_t>(d), "{}: .npy shape is too large", path);
    count *= static_cast<size_t>(d);
  }
  GDLAM_CHECK(width == 1 || width == 2 || width == 4 || width == 8, "{}: unsupported .npy dtype width {}", path, width);
  GDLAM_CHECK(bytes.size() - offset >= count * width, "{}: .npy data is truncated: {} values of {} bytes expected, {} bytes present",
              path, count, width, bytes.size() - offset);
  out.data.resize(count);
  const char* src = bytes.data() + offset;
  float* dst = out.data.data();
  switch (kind) {
    case 'f':
      GDLAM_CHECK(width == 4 || width == 8, "{}: unsupported float width {}", path, width);
      if (width == 4) Convert<float>(src, count, dst); else Convert<double>(src, count, dst);
      break;
    case 'i':
      if (width == 1) Convert<int8_t>(src, count, dst);
      else if (width == 2) Convert<int16_t>(src, count, dst);
      else if (width == 4) Convert<int32_t>(src, count, dst);
      else Convert<int64_t>(src, count, dst);
      break;
    case 'u':
    case 'b':
      if (width == 1) Convert<uint8_t>(src, count, dst);
      else if (width == 2) Convert<uint16_t>(src, count, dst);
      else if (width == 4) Convert<uint32_t>(src, count, dst);
      else Convert<uint64_t>(src, count, dst);
      break;
    default:
      throw UserError(fmt::format("{}: unsupported .npy dtype kind '{}'", path, kind));
  }
  return out;
}

void WriteNpy(const std::string& path, const std::vector<int64_t>& shape, const float* data) {
  std::string dims;
  size_t count = 1;
  for (int64_t d : shape) {
    dims += std::to_string(d) + ",";
    count *= static_cast<size_t>(d);
  }
  if (shape.size() > 1) dims.pop_back();  // (3,) for 1-D, (3,4) otherwise
  std::string header = fmt::format("{{'descr': '<f4', 'fortran_order': False, 'shape': ({}), }}", dims);
  // Version 1: magic(6) + version(2) + len(2) + header padded with spaces to a multiple of 64.
  const size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header.push_back('\n');
  std::string bytes(kMagic, 6);
  bytes.push_back('\x01');
  bytes.push_back('\x00');
  bytes.push_back(static_cast<char>(header.size() & 0xff));
  bytes.push_back(static_cast<char>(header.size() >> 8));
  bytes += header;
  bytes.append(reinterpret_cast<const char*>(data), count * sizeof(float));
  WriteFileAtomic(path, bytes);
}

}  // namespace gdlam
