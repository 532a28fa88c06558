// The host allocator's settings for tensor work: glibc's malloc hands every block above its
// mmap threshold (128 KB, raised only up to 32 MB as blocks are freed) to a fresh mmap and
// returns it on free, so a CPU step that allocates and frees its large activations each
// iteration pays a page fault per 4 KB page, every step (docs/performance.md, "The host allocator").
#pragma once

namespace gdlam {

/// Keeps large blocks in the heap and freed memory in the process (mmap and trim thresholds of
/// 256 MiB), unless the environment sets glibc's malloc itself (MALLOC_MMAP_THRESHOLD_,
/// MALLOC_TRIM_THRESHOLD_, GLIBC_TUNABLES) or GDLAM_HOST_ALLOCATOR=default asks for glibc's
/// defaults. Returns whether it changed anything. Call once, first thing in main.
bool TuneHostAllocator();

}  // namespace gdlam
