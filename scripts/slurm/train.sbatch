#!/usr/bin/env bash
# One gdlam training job under Slurm (README "Running on a cluster"): the coordinator and the
# workers are the allocation's tasks (SLURM_NTASKS = 1 + W: one worker per GPU, the coordinator
# beside the first), started by mpirun inside the allocation through scripts/launch.sh, which
# restarts a failed job from its last good checkpoint (GDLAM_MAX_RESTARTS, default 2).
#   sbatch --nodes=2 --ntasks=17 --gpus-per-node=8 scripts/slurm/train.sbatch --config C --run-dir /shared/runs/X
# From the repository's root (or set GDLAM_ROOT), on a filesystem every node sees.
#
# Preemption and the time limit: Slurm's SIGTERM to this script (`scancel --signal=TERM --batch`,
# or --signal=B:TERM@120 below: two minutes before the limit) makes the coordinator checkpoint
# after its current step; the job then requeues itself and the requeued job resumes from that
# checkpoint (--resume auto), so it ends with the tensors of a run never stopped. (A SIGTERM to
# every process of the job at once, as preemption with a grace time sends, reaches mpirun too,
# which may end the ranks before the checkpoint: the one before stays valid, the steps since are
# computed again.)
#SBATCH --job-name=gdlam
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --signal=B:TERM@120
set -euo pipefail
cd "${GDLAM_ROOT:-${SLURM_SUBMIT_DIR:-.}}"
[ -x scripts/launch.sh ] || { echo "train.sbatch: run from the repository root or set GDLAM_ROOT" >&2; exit 1; }
[ "${SLURM_NTASKS:-0}" -ge 2 ] || { echo "train.sbatch: needs --ntasks of at least 2 (the coordinator and a worker)" >&2; exit 1; }
echo "train.sbatch: job ${SLURM_JOB_ID:-?} (restart count ${SLURM_RESTART_COUNT:-0}) on ${SLURM_JOB_NODELIST:-?}, $SLURM_NTASKS tasks"
# The stopped state gets its own exit status, to tell it from the end of training.
export LAUNCH_STOPPED_EXIT=99
WORKERS=$((SLURM_NTASKS - 1)) scripts/launch.sh --max-restarts "${GDLAM_MAX_RESTARTS:-2}" "$@" --resume auto &
launch=$!
trap 'kill -TERM $launch 2> /dev/null || true' TERM INT
rc=0
while true; do  # a trapped signal interrupts wait: wait again until launch.sh has ended
  wait $launch && rc=0 || rc=$?
  kill -0 $launch 2> /dev/null || break
done
if [ "$rc" -eq 99 ]; then
  echo "train.sbatch: stopped with a checkpoint; requeueing job $SLURM_JOB_ID to continue from it"
  scontrol requeue "$SLURM_JOB_ID"
  exit 0
fi
exit "$rc"
