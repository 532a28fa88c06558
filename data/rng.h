// Deterministic random streams whose output is fixed by this code, not by the standard library
// (std::normal_distribution differs between implementations): synth and sampling stay bit-exact.
#pragma once

#include <cmath>
#include <cstdint>

namespace gdlam::data {

/// splitmix64: mixes a 64-bit value; used to derive independent stream seeds.
inline uint64_t SplitMix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}

/// A small xoshiro256** stream seeded from a list of integers (seed, episode, cause, ...).
class Rng {
 public:
  Rng(uint64_t a, uint64_t b = 0, uint64_t c = 0, uint64_t d = 0) {
    uint64_t x = SplitMix64(a) ^ SplitMix64(b + 0x632be59bd9b4e019ull) ^ SplitMix64(c + 0x85157af5ull * 3) ^
                 SplitMix64(d + 0x4f1bbcdcbfa53e0bull);
    for (auto& s : s_) s = x = SplitMix64(x);
  }
  uint64_t Next() {
    const uint64_t result = Rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = Rotl(s_[3], 45);
    return result;
  }
  /// Uniform in [0, 1).
  double Uniform() { return double(Next() >> 11) * 0x1.0p-53; }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  /// Standard normal (Box-Muller, one value per call).
  double Normal() {
    const double u1 = 1.0 - Uniform();  // (0, 1]
    const double u2 = Uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }

 private:
  static uint64_t Rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t s_[4];
};

}  // namespace gdlam::data
