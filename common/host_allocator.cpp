#include "common/host_allocator.h"

#include <cstdlib>
#include <cstring>
#include <initializer_list>

#if defined(__GLIBC__)
#include <malloc.h>  // mallopt
#endif

namespace gdlam {

bool TuneHostAllocator() {
#if defined(__GLIBC__)
  for (const char* v : {"MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES"})
    if (std::getenv(v) != nullptr) return false;  // the user's own settings win
  const char* choice = std::getenv("GDLAM_HOST_ALLOCATOR");
  if (choice != nullptr && std::strcmp(choice, "default") == 0) return false;
  constexpr int kThreshold = 256 << 20;
  // Both: setting either one alone also freezes the other at its default, which is worse than
  // glibc's own adaptive threshold (docs/performance.md).
  return mallopt(M_MMAP_THRESHOLD, kThreshold) == 1 && mallopt(M_TRIM_THRESHOLD, kThreshold) == 1;
#else
  return false;
#endif
}

}  // namespace gdlam
