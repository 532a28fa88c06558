#include "common/error.h"

#include <cstdio>
#include <cstdlib>

namespace gdlam {

void AssertFail(const char* cond, const char* file, int line, const std::string& msg) {
  std::fprintf(stderr, "gdlam bug: %s:%d: assertion '%s' failed: %s\n", file, line, cond, msg.c_str());
  std::fflush(stderr);
  std::abort();
}

}  // namespace gdlam
