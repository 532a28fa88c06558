// What the phases of `gdlam eval` share (eval/runner.cpp runs them in order: encoding,
// disentanglement, information, causal protocols, pictures, report): seeds and their streams, a
// per-phase clock, estimator progress, and a code with its groups.
#pragma once

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <cstdint>
#include <map>
#include <string>
#include <type_traits>
#include <vector>

#include "eval/neural_estimate.h"  // ProgressFn
#include "eval/split.h"            // Matrix
#include "proto/config.pb.h"       // pb::EvalConfig

namespace gdlam::eval {

using json = nlohmann::json;

/// Seconds on a steady clock.
double Now();

/// Accumulates wall time per report step and logs each as it ends (progress on long steps).
class Clock {
 public:
  template <typename F>
  auto Time(const std::string& step, F&& f) {
    spdlog::info("eval: {} ...", step);
    const double t0 = Now();
    if constexpr (std::is_void_v<decltype(f())>) {
      f();
      Done(step, t0);
    } else {
      auto r = f();
      Done(step, t0);
      return r;
    }
  }
  json ToJson() const { return json(seconds_); }

 private:
  void Done(const std::string& step, double t0) {
    const double s = Now() - t0;
    seconds_[step] += s;
    spdlog::info("eval: {} done in {:.1f} s", step, s);
  }
  std::map<std::string, double> seconds_;
};

/// splitmix64: independent random streams from (seed, pair, slot).
uint64_t Mix(uint64_t x);

/// The seeds of eval.num_seeds: eval.seed + i.
std::vector<uint64_t> Seeds(const pb::EvalConfig& e);

/// Progress with an ETA of a trainable estimator run for at most `steps` steps (early stopping
/// may end it sooner, so the ETA is an upper bound).
ProgressFn Every(const std::string& what, int steps);

struct CodeSet {
  Matrix codes;                  // [n, C]
  std::vector<int> groups;       // sizes, sum C
  bool half_split = false;       // groups are the two halves of a monolithic code
};

}  // namespace gdlam::eval
