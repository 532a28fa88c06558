// TFRecord framing (issue 12), shared by TensorBoard event files and RLDS/TFDS dataset shards:
// each record is [u64 length][masked CRC-32C of those 8 bytes][data][masked CRC-32C of data],
// little-endian. Readers verify both checksums, so damage is found at the record it hits.
#pragma once

#include <cstdint>
#include <fstream>
#include <string>

namespace gdlam {

/// TensorFlow's masked CRC-32C: ((crc >> 15) | (crc << 17)) + 0xa282ead8.
uint32_t MaskedCrc32c(const void* data, size_t n);

/// Appends one framed record to `out` (a file opened in binary mode).
void WriteTfRecord(std::ostream& out, const std::string& data);

/// Reads the records of one file in order. Memory: one record.
class TfRecordReader {
 public:
  enum class Status {
    kOk,           // *record holds the next record
    kEnd,          // clean end of file
    kBadLength,    // the length's CRC fails: the framing is lost, nothing after it can be read
    kBadData,      // the data's CRC fails: this record is damaged, the next one can be read
    kTruncated,    // the file ends inside a record
  };
  /// UserError naming the file when it cannot be opened.
  explicit TfRecordReader(const std::string& path);
  Status Next(std::string* record);
  int64_t index() const { return index_; }    // 0-based index of the record Next() last read
  uint64_t offset() const { return offset_; }  // byte offset of that record in the file
  uint64_t bytes_read() const { return pos_; }
  uint64_t file_size() const { return size_; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::ifstream in_;
  uint64_t size_ = 0, pos_ = 0, offset_ = 0;
  int64_t index_ = -1;
};

/// "record 3 at byte 1234" style text for a status other than kOk and kEnd.
const char* TfRecordStatusText(TfRecordReader::Status s);

}  // namespace gdlam
