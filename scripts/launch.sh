#!/usr/bin/env bash
# Launches `gdlam train` under mpirun with 1 coordinator + W workers (W from $WORKERS, default 2),
# with the flags this machine needs: --oversubscribe (more ranks than cores), --bind-to none (let
# the kernel spread them), --allow-run-as-root when root, the ring schedule for non-blocking
# allreduce, and OpenMP threads that wait without spinning.
# Usage: WORKERS=2 scripts/launch.sh --config configs/smoke.pbtxt --run-dir runs/demo [--resume auto]
set -euo pipefail
cd "$(dirname "$0")/.."
workers=${WORKERS:-2}
# Open MPI's default non-blocking allreduce schedule is the slowest of its four here
# (bench_allreduce); the ring keeps overlapped gradient buckets near the blocking rate.
export OMPI_MCA_coll_libnbc_iallreduce_algorithm=${OMPI_MCA_coll_libnbc_iallreduce_algorithm:-1}
# OpenMP threads sleep while they wait instead of spinning: with spinning, two jobs on the same
# cores ran 5x slower each instead of 1.2x (bench/bench_threads.sh). Set OMP_WAIT_POLICY=ACTIVE
# for a node the job has to itself.
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY-PASSIVE}
flags=(--oversubscribe --bind-to none)
[ "$(id -u)" -eq 0 ] && flags+=(--allow-run-as-root)
echo "launch: mpirun -np $((1 + workers)) (1 coordinator + $workers workers) gdlam train $*"
exec mpirun "${flags[@]}" -np $((1 + workers)) build/bin/gdlam train "$@"
