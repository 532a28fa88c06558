#include "common/tfrecord.h"

#include <cstring>
#include <filesystem>

#include "common/crc32c.h"  // Crc32c
#include "common/error.h"   // GDLAM_CHECK

namespace gdlam {

uint32_t MaskedCrc32c(const void* data, size_t n) {
  const uint32_t crc = Crc32c(data, n);
  return ((crc >> 15) | (crc << 17)) + 0xa282ead8u;
}

namespace {
// The format is little-endian; so is every target this project builds for.
void PutU32(std::ostream& out, uint32_t v) { out.write(reinterpret_cast<const char*>(&v), 4); }
}  // namespace

void WriteTfRecord(std::ostream& out, const std::string& data) {
  const uint64_t len = data.size();
  char header[8];
  std::memcpy(header, &len, 8);
  out.write(header, 8);
  PutU32(out, MaskedCrc32c(header, 8));
  out.write(data.data(), std::streamsize(data.size()));
  PutU32(out, MaskedCrc32c(data.data(), data.size()));
}

TfRecordReader::TfRecordReader(const std::string& path) : path_(path), in_(path, std::ios::binary) {
  GDLAM_CHECK(in_.good(), "{}: cannot open", path);
  std::error_code ec;
  size_ = uint64_t(std::filesystem::file_size(path, ec));
  GDLAM_CHECK(!ec, "{}: cannot read its size: {}", path, ec.message());
}

TfRecordReader::Status TfRecordReader::Next(std::string* record) {
  if (pos_ == size_) return Status::kEnd;
  ++index_;
  offset_ = pos_;
  if (size_ - pos_ < 12) return Status::kTruncated;
  char header[12];
  in_.read(header, 12);
  if (!in_) return Status::kTruncated;
  uint64_t len;
  uint32_t hcrc;
  std::memcpy(&len, header, 8);
  std::memcpy(&hcrc, header + 8, 4);
  if (hcrc != MaskedCrc32c(header, 8)) return Status::kBadLength;
  // A verified length larger than the rest of the file: cut short (copy interrupted).
  if (len > size_ - pos_ - 12 || size_ - pos_ - 12 - len < 4) return Status::kTruncated;
  record->resize(size_t(len));
  in_.read(record->data(), std::streamsize(len));
  uint32_t dcrc;
  in_.read(reinterpret_cast<char*>(&dcrc), 4);
  if (!in_) return Status::kTruncated;
  pos_ += 16 + len;
  if (dcrc != MaskedCrc32c(record->data(), record->size())) return Status::kBadData;
  return Status::kOk;
}

const char* TfRecordStatusText(TfRecordReader::Status s) {
  switch (s) {
    case TfRecordReader::Status::kOk: return "ok";
    case TfRecordReader::Status::kEnd: return "end of file";
    case TfRecordReader::Status::kBadLength: return "bad CRC of the record length (framing lost; rest of the file skipped)";
    case TfRecordReader::Status::kBadData: return "bad CRC of the record data";
    case TfRecordReader::Status::kTruncated: return "file truncated inside the record";
  }
  return "?";
}

}  // namespace gdlam
