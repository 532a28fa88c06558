#!/usr/bin/env bash
# Installs what is missing, builds, and runs the whole CTest suite (what .ci/run calls).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
./scripts/build.sh
# OpenMP threads sleep while they wait: several processes share these cores (README "Threads").
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY-PASSIVE}
echo "test: running the CTest suite"
ctest --test-dir build --output-on-failure -j "$(nproc)" "$@"
