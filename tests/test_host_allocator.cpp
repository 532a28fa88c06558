// The host allocator's settings (common/host_allocator.h): the environment's choices win, and once
// tuned a 64 MB block comes from the heap, not from a fresh mmap (glibc counts its mmapped blocks).
#include <gtest/gtest.h>
#include <malloc.h>  // mallinfo2

#include <cstdlib>
#include <cstring>
#include <initializer_list>

#include "common/host_allocator.h"

namespace gdlam {
namespace {

// The number of mmapped blocks while a block of `bytes` is held.
size_t MappedBlocksWhileHolding(size_t bytes) {
  void* p = std::malloc(bytes);
  std::memset(p, 1, bytes);
  asm volatile("" : : "g"(p) : "memory");  // the compiler may not drop the block
  const size_t held = mallinfo2().hblks;
  std::free(p);
  return held;
}

TEST(HostAllocator, TheEnvironmentWinsAndTunedLargeBlocksStayInTheHeap) {
  for (const char* v : {"MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES", "GDLAM_HOST_ALLOCATOR"})
    if (std::getenv(v) != nullptr) GTEST_SKIP() << v << " is set: glibc's defaults are not what this process has";
  constexpr size_t kBlock = size_t(64) << 20;  // above glibc's largest adaptive threshold, 32 MB
  const size_t before = mallinfo2().hblks;
  EXPECT_EQ(MappedBlocksWhileHolding(kBlock), before + 1) << "glibc's default maps a 64 MB block";

  setenv("GDLAM_HOST_ALLOCATOR", "default", 1);
  EXPECT_FALSE(TuneHostAllocator());
  unsetenv("GDLAM_HOST_ALLOCATOR");
  setenv("MALLOC_TRIM_THRESHOLD_", "1000000", 1);  // read by glibc at start only: here it only says "leave it"
  EXPECT_FALSE(TuneHostAllocator());
  unsetenv("MALLOC_TRIM_THRESHOLD_");
  EXPECT_EQ(MappedBlocksWhileHolding(kBlock), before + 1) << "a refused tuning changed nothing";

  EXPECT_TRUE(TuneHostAllocator());
  EXPECT_EQ(MappedBlocksWhileHolding(kBlock), before) << "tuned: the block comes from the heap";
}

}  // namespace
}  // namespace gdlam
