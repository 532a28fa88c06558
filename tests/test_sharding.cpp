// Sample order and sharding: a pure permutation per (seed, epoch); disjoint, equal shards that
// cover the epoch; exact resume from the global counter, also with another worker count. The
// optimizer-state layout (ZeRO-1): every float owned by exactly one worker, segments by hand.
#include <gtest/gtest.h>

#include <algorithm>
#include <set>

#include "sharding/issue_order.h"
#include "sharding/sample_order.h"
#include "sharding/shard_layout.h"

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

TEST(ShardLayout, TheHandExampleOwnsWhatItShould) {
  // One bucket of 7 floats, pieces of 4, 2 workers: pieces [0,4) and [4,7) cut 2+2 and 2+1.
  ShardLayout layout({7}, 2, 4);
  ASSERT_EQ(layout.pieces()[0].size(), 2u);
  EXPECT_EQ(layout.pieces()[0][1].counts, (std::vector<int>{2, 1}));
  const auto r0 = layout.Owned(0), r1 = layout.Owned(1);
  ASSERT_EQ(r0.size(), 2u);
  EXPECT_EQ(r0[1].flat, 4u);
  EXPECT_EQ(r0[1].shard, 2u);
  EXPECT_EQ(layout.shard_size(0), 4u);
  EXPECT_EQ(layout.shard_size(1), 3u);
  // Tensors A = [0,3) and B = [3,7).
  const std::vector<std::pair<size_t, size_t>> tensors = {{0, 3}, {3, 4}};
  const auto s0 = Segments(r0, tensors), s1 = Segments(r1, tensors);
  ASSERT_EQ(s0.size(), 2u);
  EXPECT_EQ(s0[0].tensor, 0);
  EXPECT_EQ(s0[0].count, 2u);
  EXPECT_EQ(s0[1].tensor, 1);
  EXPECT_EQ(s0[1].tensor_offset, 1u);
  EXPECT_EQ(s0[1].flat, 4u);
  EXPECT_EQ(s0[1].shard, 2u);
  ASSERT_EQ(s1.size(), 3u);  // A[2], B[0], B[3]
  EXPECT_EQ(s1[0].tensor, 0);
  EXPECT_EQ(s1[0].tensor_offset, 2u);
  EXPECT_EQ(s1[0].count, 1u);
  EXPECT_EQ(s1[1].tensor, 1);
  EXPECT_EQ(s1[1].tensor_offset, 0u);
  EXPECT_EQ(s1[1].shard, 1u);
  EXPECT_EQ(s1[2].tensor, 1);
  EXPECT_EQ(s1[2].tensor_offset, 3u);
  EXPECT_EQ(s1[2].flat, 6u);
  EXPECT_EQ(s1[2].shard, 2u);
}

TEST(ShardLayout, EveryFloatOfEveryTensorHasExactlyOneOwner) {
  const std::vector<size_t> buckets = {10, 1, 3000, 257};
  // Tensors tiling the flat space, listed out of flat order (parameters are bucketed in reverse).
  const std::vector<std::pair<size_t, size_t>> tensors = {{3011, 257}, {11, 1000}, {1011, 2000}, {10, 1}, {0, 4}, {4, 6}};
  for (int world : {1, 2, 3, 5, 8})
    for (size_t piece : {size_t(1), size_t(7), size_t(64), size_t(1) << 20}) {
      ShardLayout layout(buckets, world, piece);
      std::vector<int> owners(layout.total(), 0), tensor_hits(layout.total(), 0);
      size_t most = 0, least = SIZE_MAX;
      for (int r = 0; r < world; ++r) {
        const auto owned = layout.Owned(r);
        size_t shard = 0;
        for (const auto& p : owned) {
          EXPECT_EQ(p.shard, shard);  // shards are the parts, concatenated
          shard += p.count;
          for (size_t i = 0; i < p.count; ++i) ++owners[p.flat + i];
        }
        EXPECT_EQ(shard, layout.shard_size(r));
        most = std::max(most, shard), least = std::min(least, shard);
        for (const auto& s : Segments(owned, tensors)) {
          const auto [start, numel] = tensors[size_t(s.tensor)];
          ASSERT_EQ(s.flat, start + s.tensor_offset);
          ASSERT_LE(s.tensor_offset + s.count, numel);
          for (size_t i = 0; i < s.count; ++i) ++tensor_hits[s.flat + i];
        }
      }
      for (size_t i = 0; i < owners.size(); ++i) {
        ASSERT_EQ(owners[i], 1) << "float " << i << ", W = " << world << ", piece " << piece;
        ASSERT_EQ(tensor_hits[i], 1) << "float " << i << ", W = " << world << ", piece " << piece;
      }
      size_t pieces = 0;
      for (const auto& b : layout.pieces()) pieces += b.size();
      EXPECT_LE(most - least, pieces) << "at most one float more per piece";
    }
}

TEST(ShardLayout, PaddedPartsHaveOneSizeForNccl) {
  // Buckets of 7 and 2 floats over 3 workers. Unaligned: parts of ceil(7/3) = 3 (counts 3, 3, 1,
  // span 9) and of 1 (counts 1, 1, 0) from float 9. Aligned to 4: parts of 4 (4, 3, 0) and of 4
  // (2, 0, 0) from float 12.
  auto a = ShardLayout::Padded({7, 2}, 3, 1);
  ASSERT_EQ(a.pieces().size(), 2u);
  ASSERT_EQ(a.pieces()[0].size(), 1u);
  EXPECT_EQ(a.pieces()[0][0].part, 3u);
  EXPECT_EQ(a.pieces()[0][0].counts, (std::vector<int>{3, 3, 1}));
  EXPECT_EQ(a.pieces()[1][0].flat, 9u);
  EXPECT_EQ(a.pieces()[1][0].counts, (std::vector<int>{1, 1, 0}));
  EXPECT_EQ(a.total(), 12u);
  const auto r1 = a.Owned(1);
  ASSERT_EQ(r1.size(), 2u);
  EXPECT_EQ(r1[0].flat, 3u);
  EXPECT_EQ(r1[1].flat, 10u);
  EXPECT_EQ(r1[1].shard, 3u);
  EXPECT_EQ(a.shard_size(2), 1u);
  auto b = ShardLayout::Padded({7, 2}, 3, 4);
  EXPECT_EQ(b.pieces()[0][0].counts, (std::vector<int>{4, 3, 0}));
  EXPECT_EQ(b.pieces()[1][0].flat, 12u);
  EXPECT_EQ(b.pieces()[1][0].counts, (std::vector<int>{2, 0, 0}));
  EXPECT_EQ(b.pieces()[1][0].part_offset(2), 20u);
  EXPECT_EQ(b.total(), 24u);
  EXPECT_TRUE(b.Owned(2).empty());
}

TEST(ShardLayout, PaddedEveryRealFloatHasOneOwnerAndPaddingNone) {
  const std::vector<size_t> buckets = {10, 1, 3000, 257, 64};
  for (int world : {1, 2, 3, 5, 8})
    for (size_t align : {size_t(1), size_t(16), size_t(64)}) {
      auto layout = ShardLayout::Padded(buckets, world, align);
      std::vector<int> owners(layout.total(), 0), real(layout.total(), 0);
      size_t flat = 0;
      for (size_t k = 0; k < buckets.size(); ++k) {
        const auto& p = layout.pieces()[k].at(0);
        EXPECT_EQ(p.flat, flat) << "pieces follow one another";
        EXPECT_EQ(p.part % align, 0u);
        EXPECT_GE(p.part * size_t(world), buckets[k]);
        EXPECT_LT(p.part - (buckets[k] + size_t(world) - 1) / size_t(world), align) << "no more padding than needed";
        for (size_t i = 0; i < buckets[k]; ++i) real[p.flat + i] = 1;  // the bucket's floats come first
        for (int r = 0; r < world; ++r) EXPECT_EQ(p.part_offset(r), p.flat + size_t(r) * p.part);
        flat += p.part * size_t(world);
      }
      EXPECT_EQ(flat, layout.total());
      for (int r = 0; r < world; ++r)
        for (const auto& part : layout.Owned(r))
          for (size_t i = 0; i < part.count; ++i) ++owners[part.flat + i];
      for (size_t i = 0; i < owners.size(); ++i)
        ASSERT_EQ(owners[i], real[i]) << "float " << i << ", W = " << world << ", align " << align;
    }
}

}  // namespace
TEST(IssueOrder, BucketsStartInOrderWhateverOrderTheyFill) {
  // Buckets of 2, 1 and 2 gradients; backward fills bucket 2 first, then 1, then 0.
  IssueOrder o({2, 1, 2});
  EXPECT_TRUE(o.Ready(2).empty());
  EXPECT_TRUE(o.Ready(2).empty());  // bucket 2 is full but 0 and 1 are not started
  EXPECT_TRUE(o.Ready(1).empty());
  EXPECT_TRUE(o.Ready(0).empty());
  EXPECT_EQ(o.started(), 0);
  EXPECT_EQ(o.Ready(0), (std::vector<int>{0, 1, 2}));  // the last gradient of 0 releases all three
  EXPECT_TRUE(o.all_started());
  o.Reset();  // the next backward, in backward's usual order
  EXPECT_EQ(o.started(), 0);
  EXPECT_TRUE(o.Ready(0).empty());
  EXPECT_EQ(o.Ready(0), (std::vector<int>{0}));
  EXPECT_EQ(o.Ready(1), (std::vector<int>{1}));
  EXPECT_TRUE(o.Ready(2).empty());
  EXPECT_EQ(o.Ready(2), (std::vector<int>{2}));
  EXPECT_DEATH(o.Ready(2), "bucket 2 got more than its 2 gradients");  // a bug: aborts naming it
}

}  // namespace gdlam::sharding
