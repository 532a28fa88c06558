// Sample order and sharding: a pure permutation per (seed, epoch); disjoint, equal shards that
// cover the epoch; exact resume from the global counter, also with another worker count.
#include <gtest/gtest.h>

#include <algorithm>
#include <set>

#include "sharding/sample_order.h"

namespace gdlam::sharding {
namespace {

TEST(Sharding, EpochPermutationIsAPermutation) {
  for (uint64_t n : {1ull, 2ull, 3ull, 7ull, 64ull, 1000ull, 4097ull}) {
    EpochPermutation p(n, 42, 0);
    std::vector<uint64_t> v;
    for (uint64_t i = 0; i < n; ++i) v.push_back(p(i));
    std::sort(v.begin(), v.end());
    for (uint64_t i = 0; i < n; ++i) ASSERT_EQ(v[i], i) << "n = " << n;
  }
}

TEST(Sharding, OrderIsAPureFunctionOfSeedAndEpoch) {
  EpochPermutation a(1000, 1, 0), b(1000, 1, 0), c(1000, 1, 1), d(1000, 2, 0);
  int same_c = 0, same_d = 0;
  for (uint64_t i = 0; i < 1000; ++i) {
    EXPECT_EQ(a(i), b(i));
    same_c += a(i) == c(i);
    same_d += a(i) == d(i);
  }
  EXPECT_LT(same_c, 20);
  EXPECT_LT(same_d, 20);
  int fixed = 0;  // a shuffle, not the identity
  for (uint64_t i = 0; i < 1000; ++i) fixed += a(i) == i;
  EXPECT_LT(fixed, 20);
}

TEST(Sharding, ShardsAreDisjointEqualAndCoverTheEpoch) {
  const uint64_t n = 96;
  const int W = 3, b = 4;  // 8 steps of 12 pairs make one epoch
  std::multiset<uint64_t> seen;
  for (uint64_t step = 0; step < 8; ++step)
    for (int r = 0; r < W; ++r) {
      const auto batch = WorkerBatch(n, 7, StepPosition(step, W, b), W, r, b);
      EXPECT_EQ(batch.size(), size_t(b));
      seen.insert(batch.begin(), batch.end());
    }
  ASSERT_EQ(seen.size(), n);
  for (uint64_t i = 0; i < n; ++i) EXPECT_EQ(seen.count(i), 1u) << "pair " << i;
}

TEST(Sharding, ResumeFromCounterIsExact) {
  const uint64_t n = 50;  // not a multiple of the global batch: batches straddle epochs
  std::vector<uint64_t> uninterrupted, resumed;
  for (uint64_t step = 0; step < 20; ++step)
    for (int r = 0; r < 2; ++r) {
      auto v = WorkerBatch(n, 3, StepPosition(step, 2, 3), 2, r, 3);
      uninterrupted.insert(uninterrupted.end(), v.begin(), v.end());
    }
  // "Crash" after step 9: a fresh process only knows the counter.
  for (uint64_t step = 0; step < 20; ++step)
    for (int r = 0; r < 2; ++r) {
      const uint64_t position = step < 10 ? StepPosition(step, 2, 3) : 60 + (step - 10) * 6;
      auto v = WorkerBatch(n, 3, position, 2, r, 3);
      resumed.insert(resumed.end(), v.begin(), v.end());
    }
  EXPECT_EQ(uninterrupted, resumed);
  for (size_t p = 0; p < uninterrupted.size(); ++p) EXPECT_EQ(uninterrupted[p], SampleAt(n, 3, p));
}

TEST(Sharding, ReshardingToAnotherWorkerCountContinuesTheStream) {
  const uint64_t n = 40;
  // 5 steps with W = 2 x 4 pairs, then W = 4 x 2 pairs (same global batch), then W = 1 x 3.
  std::vector<uint64_t> got;
  uint64_t position = 0;
  auto run = [&](int W, int b, int steps) {
    for (int s = 0; s < steps; ++s, position += uint64_t(W * b))
      for (int r = 0; r < W; ++r) {
        auto v = WorkerBatch(n, 9, position, W, r, b);
        got.insert(got.end(), v.begin(), v.end());
      }
  };
  run(2, 4, 5);
  run(4, 2, 5);
  run(1, 3, 7);
  for (size_t p = 0; p < got.size(); ++p) ASSERT_EQ(got[p], SampleAt(n, 9, p)) << "position " << p;
}

}  // namespace
}  // namespace gdlam::sharding
