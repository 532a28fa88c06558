#include "eval/phase_common.h"

#include <chrono>
#include <cmath>
#include <memory>

#include "common/progress.h"  // Progress

namespace gdlam::eval {

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

uint64_t Mix(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

std::vector<uint64_t> Seeds(const pb::EvalConfig& e) {
  std::vector<uint64_t> s;
  for (int i = 0; i < e.num_seeds(); ++i) s.push_back(e.seed() + uint64_t(i));
  return s;
}

ProgressFn Every(const std::string& what, int steps) {
  auto p = std::make_shared<Progress>("eval: " + what, steps, "steps (at most)");
  return [p](int step, double val) { p->Update(step, std::isnan(val) ? "" : fmt::format("validation {:.4f}", val)); };
}

}  // namespace gdlam::eval
