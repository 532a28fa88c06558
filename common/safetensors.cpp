#include "common/safetensors.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <nlohmann/json.hpp>  // nlohmann::json

#include <algorithm>
#include <cstring>
#include <limits>

#include "common/atomic_file.h"  // WriteFileAtomic
#include "common/error.h"        // GDLAM_CHECK, UserError

namespace gdlam {

namespace {

// A header larger than this is not a plausible safetensors header (the ViT-g one is ~60 KiB).
constexpr uint64_t kMaxHeader = 100ull << 20;

struct DtypeInfo {
  const char* name;
  StDtype dtype;
  size_t size;
};
constexpr DtypeInfo kDtypes[] = {{"F64", StDtype::kF64, 8}, {"F32", StDtype::kF32, 4}, {"F16", StDtype::kF16, 2},
                                 {"BF16", StDtype::kBF16, 2}, {"I64", StDtype::kI64, 8}, {"I32", StDtype::kI32, 4},
                                 {"I16", StDtype::kI16, 2},   {"I8", StDtype::kI8, 1},   {"U8", StDtype::kU8, 1},
                                 {"BOOL", StDtype::kBool, 1}};

float HalfToFloat(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000) << 16;
  uint32_t exp = (h >> 10) & 0x1f, mant = h & 0x3ff, bits;
  if (exp == 0) {
    if (mant == 0) {
      bits = sign;
    } else {  // subnormal: normalise
      exp = 127 - 15 + 1;
      while (!(mant & 0x400)) mant <<= 1, --exp;
      bits = sign | (exp << 23) | ((mant & 0x3ff) << 13);
    }
  } else if (exp == 31) {
    bits = sign | 0x7f800000u | (mant << 13);
  } else {
    bits = sign | ((exp + 127 - 15) << 23) | (mant << 13);
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

}  // namespace

size_t DtypeSize(StDtype d) {
  for (const auto& i : kDtypes)
    if (i.dtype == d) return i.size;
  return 0;
}

const char* DtypeName(StDtype d) {
  for (const auto& i : kDtypes)
    if (i.dtype == d) return i.name;
  return "?";
}

int64_t TensorView::numel() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

std::unique_ptr<SafetensorsFile> SafetensorsFile::Open(const std::string& path) {
  std::unique_ptr<SafetensorsFile> f(new SafetensorsFile());
  f->path_ = path;
  const int fd = ::open(path.c_str(), O_RDONLY);
  GDLAM_CHECK(fd >= 0, "{}: cannot open weights file: {}", path, std::strerror(errno));
  struct stat st;
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    throw UserError(fmt::format("{}: not a regular file", path));
  }
  f->map_size_ = size_t(st.st_size);
  if (f->map_size_ > 0) {
    void* m = ::mmap(nullptr, f->map_size_, PROT_READ, MAP_PRIVATE, fd, 0);
    ::close(fd);
    GDLAM_CHECK(m != MAP_FAILED, "{}: cannot map the file: {}", path, std::strerror(errno));
    f->map_ = m;
  } else {
    ::close(fd);
  }
  f->Parse(static_cast<const uint8_t*>(f->map_), f->map_size_);
  return f;
}

std::unique_ptr<SafetensorsFile> SafetensorsFile::FromBytes(std::string bytes, const std::string& name) {
  std::unique_ptr<SafetensorsFile> f(new SafetensorsFile());
  f->path_ = name;
  f->owned_ = std::move(bytes);
  f->Parse(reinterpret_cast<const uint8_t*>(f->owned_.data()), f->owned_.size());
  return f;
}

SafetensorsFile::~SafetensorsFile() {
  if (map_) ::munmap(map_, map_size_);
}

void SafetensorsFile::Parse(const uint8_t* bytes, size_t size) {
  const std::string& p = path_;
  GDLAM_CHECK(size >= 8, "{}: truncated: {} bytes, a safetensors file starts with an 8-byte header length", p, size);
  uint64_t n = 0;
  for (int i = 0; i < 8; ++i) n |= uint64_t(bytes[i]) << (8 * i);
  GDLAM_CHECK(n <= kMaxHeader, "{}: header length {} is implausible (not a safetensors file?)", p, n);
  GDLAM_CHECK(n <= size - 8, "{}: truncated: header length {} but only {} bytes follow", p, n, size - 8);
  const uint8_t* data = bytes + 8 + n;
  const uint64_t data_size = size - 8 - n;

  nlohmann::json header;
  try {
    header = nlohmann::json::parse(bytes + 8, bytes + 8 + n);
  } catch (const nlohmann::json::exception& e) {
    throw UserError(fmt::format("{}: header is not valid JSON ({})", p, e.what()));
  }
  GDLAM_CHECK(header.is_object(), "{}: header is not a JSON object", p);
  std::vector<std::pair<uint64_t, uint64_t>> spans;  // [tensor] byte range
  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const auto& v = it.value();
    if (name == "__metadata__") {
      GDLAM_CHECK(v.is_object(), "{}: __metadata__ is not an object", p);
      for (auto m = v.begin(); m != v.end(); ++m)
        if (m.value().is_string()) metadata_[m.key()] = m.value().get<std::string>();
      continue;
    }
    const std::string where = fmt::format("{}: tensor '{}'", p, name);
    GDLAM_CHECK(v.is_object() && v.contains("dtype") && v.contains("shape") && v.contains("data_offsets"),
                "{}: expected an object with dtype, shape and data_offsets", where);
    GDLAM_CHECK(v["dtype"].is_string(), "{}: dtype is not a string", where);
    const std::string dtype = v["dtype"].get<std::string>();
    const DtypeInfo* info = nullptr;
    for (const auto& d : kDtypes)
      if (dtype == d.name) info = &d;
    GDLAM_CHECK(info != nullptr, "{}: unsupported dtype '{}'", where, dtype);
    TensorView t;
    t.dtype = info->dtype;
    GDLAM_CHECK(v["shape"].is_array() && v["shape"].size() <= 16, "{}: shape is not an array of at most 16 dims", where);
    uint64_t numel = 1;
    for (const auto& d : v["shape"]) {
      GDLAM_CHECK(d.is_number_unsigned() || (d.is_number_integer() && d.get<int64_t>() >= 0),
                  "{}: shape holds a negative or non-integer dimension", where);
      const uint64_t dim = d.get<uint64_t>();
      GDLAM_CHECK(dim == 0 || numel <= (uint64_t(1) << 50) / dim, "{}: shape is too large", where);
      numel *= dim;
      t.shape.push_back(int64_t(dim));
    }
    const auto& off = v["data_offsets"];
    GDLAM_CHECK(off.is_array() && off.size() == 2 && off[0].is_number_unsigned() && off[1].is_number_unsigned(),
                "{}: data_offsets must be two non-negative integers", where);
    const uint64_t begin = off[0].get<uint64_t>(), end = off[1].get<uint64_t>();
    GDLAM_CHECK(begin <= end && end <= data_size, "{}: data_offsets [{}, {}] fall outside the {} data bytes (truncated file?)",
                where, begin, end, data_size);
    GDLAM_CHECK(end - begin == numel * info->size, "{}: {} bytes for shape of {} {} values ({} bytes expected)", where,
                end - begin, numel, dtype, numel * info->size);
    t.data = data + begin;
    t.nbytes = size_t(end - begin);
    spans.emplace_back(begin, end);
    tensors_.emplace(name, std::move(t));
  }
  std::sort(spans.begin(), spans.end());
  for (size_t i = 1; i < spans.size(); ++i)
    GDLAM_CHECK(spans[i].first >= spans[i - 1].second, "{}: two tensors overlap at byte {}", p, spans[i].first);
}

const TensorView& SafetensorsFile::at(const std::string& name) const {
  auto it = tensors_.find(name);
  GDLAM_CHECK(it != tensors_.end(), "{}: no tensor named '{}'", path_, name);
  return it->second;
}

std::vector<float> ToFloat32(const TensorView& t, const std::string& where) {
  const size_t n = size_t(t.numel());
  std::vector<float> out(n);
  switch (t.dtype) {
    case StDtype::kF32:
      std::memcpy(out.data(), t.data, n * 4);
      break;
    case StDtype::kF64:
      for (size_t i = 0; i < n; ++i) {
        double d;
        std::memcpy(&d, t.data + 8 * i, 8);
        out[i] = float(d);
      }
      break;
    case StDtype::kF16:
      for (size_t i = 0; i < n; ++i) out[i] = HalfToFloat(uint16_t(t.data[2 * i] | (t.data[2 * i + 1] << 8)));
      break;
    case StDtype::kBF16:
      for (size_t i = 0; i < n; ++i) {
        const uint32_t bits = uint32_t(t.data[2 * i] | (t.data[2 * i + 1] << 8)) << 16;
        std::memcpy(&out[i], &bits, 4);
      }
      break;
    default:
      throw UserError(fmt::format("{}: dtype {} is not floating point", where, DtypeName(t.dtype)));
  }
  return out;
}

void WriteSafetensors(const std::string& path, const std::map<std::string, TensorToWrite>& tensors,
                      const std::map<std::string, std::string>& metadata) {
  nlohmann::json header = nlohmann::json::object();
  if (!metadata.empty()) header["__metadata__"] = metadata;
  std::string body;
  for (const auto& [name, t] : tensors) {
    int64_t numel = 1;
    for (int64_t d : t.shape) numel *= d;
    GDLAM_ASSERT(numel == int64_t(t.values.size()), "{}: shape holds {} values, {} given", name, numel, t.values.size());
    const uint64_t begin = body.size();
    body.append(reinterpret_cast<const char*>(t.values.data()), t.values.size() * 4);
    header[name] = {{"dtype", "F32"}, {"shape", t.shape}, {"data_offsets", {begin, uint64_t(body.size())}}};
  }
  std::string json = header.dump();
  json.append((8 - json.size() % 8) % 8, ' ');  // the format pads the header to 8 bytes
  std::string out(8, '\0');
  const uint64_t n = json.size();
  for (int i = 0; i < 8; ++i) out[size_t(i)] = char((n >> (8 * i)) & 0xff);
  WriteFileAtomic(path, out + json + body);
}

}  // namespace gdlam
