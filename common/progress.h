// Progress of a long phase with an ETA (issue 9), for every command that can run for minutes:
// on a terminal one line on stderr redrawn in place (at most 4 times a second); otherwise an
// info log line every few seconds. Silent for the first 2 s, so quick phases print nothing, and
// silent when the log level is above info.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

namespace gdlam {

/// "1:02:03" (hours unbounded).
std::string Hms(double seconds);

class Progress {
 public:
  /// `what` names the phase ("MINE seed 1"), `total` the work in `unit`s ("steps", "pairs").
  Progress(std::string what, double total, std::string unit, double log_every_s = 5);
  ~Progress();
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;

  /// `done` of `total` finished; `detail` is appended ("validation 0.41 bits"). The ETA is the
  /// rate since the first update, so work resumed at step 2,750 is not counted as done here.
  void Update(double done, const std::string& detail = "");
  void set_total(double total) { total_ = total; }

  /// (done, total) callbacks for library code that reports counts: a Progress kept alive by
  /// the callback itself.
  using Callback = std::function<void(int64_t done, int64_t total)>;
  static Callback Counter(std::string what, std::string unit);

 private:
  using Clock = std::chrono::steady_clock;
  std::string what_, unit_;
  double total_ = 0, log_every_s_ = 5;
  Clock::time_point start_, last_, first_;
  double first_done_ = 0;  // `done` at the first update: the rate counts what was done since
  bool tty_ = false, drawn_ = false, started_ = false, updated_ = false;
};

}  // namespace gdlam
