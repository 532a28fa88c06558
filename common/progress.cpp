#include "common/progress.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>

#include <unistd.h>  // isatty

namespace gdlam {

namespace {
double Seconds(std::chrono::steady_clock::duration d) { return std::chrono::duration<double>(d).count(); }
constexpr double kQuietS = 2;  // phases shorter than this print nothing
}  // namespace

std::string Hms(double seconds) {
  const int64_t s = int64_t(std::max(0.0, seconds));
  return fmt::format("{}:{:02d}:{:02d}", s / 3600, (s / 60) % 60, s % 60);
}

Progress::Progress(std::string what, double total, std::string unit, double log_every_s)
    : what_(std::move(what)), unit_(std::move(unit)), total_(total), log_every_s_(log_every_s),
      start_(Clock::now()), last_(start_), tty_(::isatty(STDERR_FILENO) == 1) {}

Progress::~Progress() {
  if (drawn_) std::fputc('\n', stderr);
}

Progress::Callback Progress::Counter(std::string what, std::string unit) {
  auto p = std::make_shared<Progress>(std::move(what), 0, std::move(unit));
  return [p](int64_t done, int64_t total) {
    p->set_total(double(total));
    p->Update(double(done));
  };
}

void Progress::Update(double done, const std::string& detail) {
  if (!spdlog::should_log(spdlog::level::info)) return;
  const auto now = Clock::now();
  if (!updated_) {
    updated_ = true;
    first_ = now;
    first_done_ = done;
  }
  const double elapsed = Seconds(now - start_), since = Seconds(now - last_);
  if (elapsed < kQuietS) return;
  if (started_ && since < (tty_ ? 0.25 : log_every_s_)) return;
  started_ = true;
  last_ = now;
  const double frac = total_ > 0 ? std::min(1.0, done / total_) : 0;
  const double rate_done = done - first_done_, rate_s = Seconds(now - first_);
  const std::string eta = rate_done > 0 ? Hms(rate_s / rate_done * std::max(0.0, total_ - done)) : "?";
  const std::string line = fmt::format("{}: {:.0f}/{:.0f} {} ({:.0f}%), {} elapsed, ETA {}{}{}", what_, done, total_,
                                       unit_, 100 * frac, Hms(elapsed), eta, detail.empty() ? "" : ", ", detail);
  if (tty_) {
    std::fprintf(stderr, "\r%s\033[K", line.c_str());
    std::fflush(stderr);
    drawn_ = true;
  } else {
    spdlog::info("{}", line);
  }
}

}  // namespace gdlam
