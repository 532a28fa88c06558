// The two kinds of failure (STYLE "Errors"): a user mistake is a UserError carrying one sentence
// that names the file, field or index; a broken invariant is a bug and aborts via GDLAM_ASSERT.
#pragma once

#include <fmt/format.h>  // fmt::format

#include <stdexcept>
#include <string>

namespace gdlam {

/// A mistake the user can fix (config, paths, videos, weights). apps/ prints what() and exits 1.
class UserError : public std::runtime_error {
 public:
  explicit UserError(const std::string& msg) : std::runtime_error(msg) {}
};

[[noreturn]] void AssertFail(const char* cond, const char* file, int line, const std::string& msg);

}  // namespace gdlam

/// Throws gdlam::UserError(fmt::format(...)) unless cond holds.
#define GDLAM_CHECK(cond, ...) \
  do { if (!(cond)) throw ::gdlam::UserError(fmt::format(__VA_ARGS__)); } while (0)

/// Internal invariant: prints "gdlam bug" with the location and aborts.
#define GDLAM_ASSERT(cond, ...) \
  do { if (!(cond)) ::gdlam::AssertFail(#cond, __FILE__, __LINE__, fmt::format(__VA_ARGS__)); } while (0)
