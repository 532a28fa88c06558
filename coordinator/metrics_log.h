// Rank 0's logs: metrics.jsonl (one JSON object a logged step) and a TensorBoard event file
// (events.out.tfevents.*: records of [u64 length][masked CRC-32C of it][Event proto][masked CRC]).
#pragma once

#include <cstdint>
#include <fstream>
#include <map>
#include <string>

namespace gdlam::coordinator {

/// TensorBoard's event file: TFRecord framing (common/tfrecord.h) of our own Event proto.
class EventWriter {
 public:
  explicit EventWriter(const std::string& run_dir);
  void Scalars(int64_t step, const std::map<std::string, double>& values);
  const std::string& path() const { return path_; }

 private:
  void Write(const std::string& event_bytes);
  std::string path_;
  std::ofstream out_;
};

class MetricsLog {
 public:
  explicit MetricsLog(const std::string& run_dir);
  void Log(int64_t step, const std::map<std::string, double>& values);
  const std::string& jsonl_path() const { return jsonl_path_; }
  const std::string& events_path() const { return events_.path(); }

 private:
  std::string jsonl_path_;
  std::ofstream jsonl_;
  EventWriter events_;
};

}  // namespace gdlam::coordinator
