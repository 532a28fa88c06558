#!/usr/bin/env bash
# Installs what is missing, builds, and runs the whole CTest suite (what .ci/run calls).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
./scripts/build.sh
echo "test: running the CTest suite"
ctest --test-dir build --output-on-failure -j "$(nproc)" "$@"
