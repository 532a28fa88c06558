#!/usr/bin/env bash
# Configures (once) and builds gdlam into build/ with Ninja. Incremental: fast when up to date.
set -euo pipefail
cd "$(dirname "$0")/.."
jobs=$(nproc)
if [ ! -f build/build.ninja ]; then
  echo "build: configuring build/ (Release, Ninja)"
  cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
fi
echo "build: compiling with $jobs job(s)"
ninja -C build -j "$jobs" | grep -v '^\[' || true
test "${PIPESTATUS[0]}" -eq 0
