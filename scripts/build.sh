#!/usr/bin/env bash
# Configures (once) and builds gdlam into build/ with Ninja. Incremental: fast when up to date.
set -euo pipefail
cd "$(dirname "$0")/.."
jobs=$(nproc)
# The CUDA toolkit's usual home: with nvcc found, the CUDA code path is compiled too (cmake/Torch.cmake).
if ! command -v nvcc >/dev/null && [ -x /usr/local/cuda/bin/nvcc ]; then export PATH=/usr/local/cuda/bin:$PATH; fi
mkdir -p build
if [ ! -f build/build.ninja ]; then
  echo "build: configuring build/ (Release, Ninja${GDLAM_CMAKE_ARGS:+, $GDLAM_CMAKE_ARGS})"
  # shellcheck disable=SC2086  # GDLAM_CMAKE_ARGS: extra cmake options, e.g. -DGDLAM_CUDA=OFF
  cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release ${GDLAM_CMAKE_ARGS:-} >build/configure.log 2>&1 || {
    tail -n 30 build/configure.log >&2; echo "build: FAILED: cmake could not configure (full log: build/configure.log)" >&2; exit 1; }
  grep '^-- gdlam:' build/configure.log || true
fi
echo "build: compiling with $jobs job(s)"
ninja -C build -j "$jobs" | grep -v '^\[' || true
test "${PIPESTATUS[0]}" -eq 0
