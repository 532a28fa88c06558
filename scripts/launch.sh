#!/usr/bin/env bash
# Launches `gdlam train` under mpirun with 1 coordinator + W workers (W from $WORKERS, default 2),
# with the flags this machine needs: --oversubscribe (more ranks than cores), --bind-to none (let
# the kernel spread them), --allow-run-as-root when root.
# Usage: WORKERS=2 scripts/launch.sh --config configs/smoke.pbtxt --run-dir runs/demo [--resume auto]
set -euo pipefail
cd "$(dirname "$0")/.."
workers=${WORKERS:-2}
flags=(--oversubscribe --bind-to none)
[ "$(id -u)" -eq 0 ] && flags+=(--allow-run-as-root)
echo "launch: mpirun -np $((1 + workers)) (1 coordinator + $workers workers) gdlam train $*"
exec mpirun "${flags[@]}" -np $((1 + workers)) build/bin/gdlam train "$@"
