#include "coordinator/metrics_log.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>

#include "common/tfrecord.h"  // WriteTfRecord
#include "common/error.h"     // GDLAM_CHECK
#include "proto/event.pb.h"   // tb::Event

namespace gdlam::coordinator {

namespace {
double WallTime() { return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count(); }
}  // namespace

EventWriter::EventWriter(const std::string& run_dir) {
  char host[256] = "host";
  ::gethostname(host, sizeof(host) - 1);
  path_ = (std::filesystem::path(run_dir) /
           fmt::format("events.out.tfevents.{}.{}.{}.gdlam", int64_t(WallTime()), host, ::getpid()))
              .string();
  out_.open(path_, std::ios::binary | std::ios::app);
  GDLAM_CHECK(out_.good(), "{}: cannot open the TensorBoard event file", path_);
  tb::Event first;
  first.set_wall_time(WallTime());
  first.set_file_version("brain.Event:2");
  Write(first.SerializeAsString());
}

void EventWriter::Write(const std::string& data) {
  WriteTfRecord(out_, data);
  out_.flush();
}

void EventWriter::Scalars(int64_t step, const std::map<std::string, double>& values) {
  tb::Event e;
  e.set_wall_time(WallTime());
  e.set_step(step);
  for (const auto& [tag, v] : values) {
    auto* s = e.mutable_summary()->add_value();
    s->set_tag(tag);
    s->set_simple_value(float(v));
  }
  Write(e.SerializeAsString());
}

MetricsLog::MetricsLog(const std::string& run_dir)
    : jsonl_path_((std::filesystem::path(run_dir) / "metrics.jsonl").string()), events_(run_dir) {
  jsonl_.open(jsonl_path_, std::ios::app);
  GDLAM_CHECK(jsonl_.good(), "{}: cannot open for appending", jsonl_path_);
}

void MetricsLog::Log(int64_t step, const std::map<std::string, double>& values) {
  std::string line = fmt::format("{{\"step\": {}", step);
  for (const auto& [k, v] : values)
    line += std::isfinite(v) ? fmt::format(", \"{}\": {:.9g}", k, v) : fmt::format(", \"{}\": null", k);
  line += "}\n";
  jsonl_ << line;
  jsonl_.flush();
  events_.Scalars(step, values);
}

}  // namespace gdlam::coordinator
