#!/usr/bin/env bash
# Launches `gdlam train` under mpirun with 1 coordinator + W workers (W from $WORKERS, default 2),
# with the flags this machine needs: --oversubscribe (more ranks than cores), --bind-to none (let
# the kernel spread them), --allow-run-as-root when root, the ring schedule for non-blocking
# allreduce, and OpenMP threads that wait without spinning.
# Usage: WORKERS=2 scripts/launch.sh [--max-restarts N] [--hostfile F] --config C --run-dir DIR [train flags]
#
# --max-restarts N supervises the job: when it ends non-zero (a rank killed or crashed, the
# watchdog fired, a host lost, a checkpoint that could not be written), the supervisor waits
# (LAUNCH_BACKOFF_S seconds, default 5, doubling up to 60) and starts it again with
# --resume auto, which takes the newest checkpoint that verifies; up to N times. Each restart is
# logged with its cause, appended to DIR/restarts.jsonl, and counted in metrics.jsonl
# ("restarts"); after N it stops with the last cause and that attempt's exit status. Exit 3 (more
# non-finite steps in a row than allowed) is not restarted: the same state would diverge again.
# Every attempt's output also goes to DIR/launch.log. A stop by signal or --stop-at-step exits 0
# and is not restarted; INT or TERM to this script is passed to the coordinator as such a stop
# (during the back-off between attempts it ends the supervisor, the newest good checkpoint kept). --hostfile F is passed to mpirun (a job across hosts, README "Running on
# a cluster"); extra mpirun flags go in LAUNCH_MPIRUN_FLAGS; LAUNCH_GDLAM names another binary;
# LAUNCH_STOPPED_EXIT gives a stop with a checkpoint its own exit status (scripts/slurm/train.sbatch
# requeues on it).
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
flags=(--oversubscribe --bind-to none -x OMP_WAIT_POLICY -x OMPI_MCA_coll_libnbc_iallreduce_algorithm)
[ "$(id -u)" -eq 0 ] && flags+=(--allow-run-as-root)
# shellcheck disable=SC2206  # word splitting intended: extra mpirun flags
flags+=(${LAUNCH_MPIRUN_FLAGS:-})
max_restarts=""
args=()
while [ $# -gt 0 ]; do
  case $1 in
    --max-restarts) max_restarts=${2:?--max-restarts needs a number}; shift 2 ;;
    --max-restarts=*) max_restarts=${1#*=}; shift ;;
    --hostfile) flags+=(--hostfile "${2:?--hostfile needs a file}"); shift 2 ;;
    --hostfile=*) flags+=(--hostfile "${1#*=}"); shift ;;
    *) args+=("$1"); shift ;;
  esac
done
gdlam=${LAUNCH_GDLAM:-build/bin/gdlam}
train=("$gdlam" train "${args[@]}")
echo "launch: mpirun -np $((1 + workers)) (1 coordinator + $workers workers) gdlam train ${args[*]}"
[ -n "$max_restarts" ] || exec mpirun "${flags[@]}" -np $((1 + workers)) "${train[@]}"

[[ $max_restarts =~ ^[0-9]+$ ]] || { echo "launch: --max-restarts $max_restarts: expected a whole number" >&2; exit 1; }
run_dir=""
for ((i = 0; i < ${#args[@]}; ++i)); do
  case ${args[i]} in --run-dir) run_dir=${args[i + 1]:-} ;; --run-dir=*) run_dir=${args[i]#*=} ;; esac
done
[ -n "$run_dir" ] || { echo "launch: --max-restarts needs --run-dir (where the restarts are recorded)" >&2; exit 1; }
mkdir -p "$run_dir"
# Restarts resume from the newest good checkpoint, whatever --resume the first attempt had.
resumed=()
for ((i = 0; i < ${#args[@]}; ++i)); do
  case ${args[i]} in --resume) ((++i)) ;; --resume=*) ;; *) resumed+=("${args[i]}") ;; esac
done
resumed=("$gdlam" train "${resumed[@]}" --resume auto)

# The cause of an attempt's end, from its output: what the job said last about it.
cause_of() {
  local out=$1 line
  for pattern in 'watchdog: ' 'exited on signal' 'gdlam: error: ' '\] \[error\] ' 'lost communication|lost connection|unable to reach' \
                 'terminated|aborted|killed'; do
    line=$(grep -E -- "$pattern" "$out" | grep -v -E 'Per user-direction|^-+$' | tail -n 1 | sed -E 's/^\[[^]]*\] //; s/[[:space:]]+/ /g')
    # mpirun names the host it lost on a line of its own below.
    [[ $line != *"lost communication"* ]] || line+=" ($(grep -m 1 -o 'Remote daemon:.*' "$out" | sed -E 's/[[:space:]]+/ /g'))"
    [ -z "$line" ] || { printf '%s' "${line:0:300}"; return; }
  done
  printf 'no message'
}

# INT or TERM to the supervisor (Ctrl-C, a scheduler) stops the job as a signal to the
# coordinator does: it checkpoints after the current step and every rank exits; no restart.
# mpirun runs in a session of its own so that a terminal's Ctrl-C reaches only this script.
stopping=0 mpirun_pid="" out="" sleep_pid=""
on_signal() {
  # A second signal ends the job at once (mpirun passes TERM to every rank): a coordinator that
  # hangs in its setup, waiting on a dead worker, cannot take the stop to its first step.
  if [ "$stopping" -eq 1 ] && [ -n "$mpirun_pid" ]; then
    echo "launch: a second signal: ending the job now" >&2
    kill -TERM "$mpirun_pid" 2> /dev/null || true
    return
  fi
  stopping=1
  [ -z "$sleep_pid" ] || kill "$sleep_pid" 2> /dev/null || true  # the back-off between attempts
  local coord
  coord=$(cat "$run_dir/rank-0.pid" 2> /dev/null || true)
  if [ -n "$coord" ] && kill -TERM "$coord" 2> /dev/null; then
    echo "launch: signal received: the coordinator (pid $coord) checkpoints and stops the job" >&2
  elif [ -n "$mpirun_pid" ]; then
    kill -TERM "$mpirun_pid" 2> /dev/null || true
  fi
}
trap on_signal INT TERM
trap 'rm -f "$out"' EXIT

attempt=0 delay=${LAUNCH_BACKOFF_S:-5}
export GDLAM_RESTARTS=0 GDLAM_RESTART_CAUSE=""
flags+=(-x GDLAM_RESTARTS -x GDLAM_RESTART_CAUSE)
cmd=("${train[@]}")
while true; do
  out=$(mktemp)
  t0=$SECONDS
  rm -f "$run_dir/rank-0.pid"  # the previous attempt's
  setsid -w mpirun "${flags[@]}" -np $((1 + workers)) "${cmd[@]}" > "$out" 2>&1 < /dev/null &
  mpirun_pid=$!
  # A stop that came since the back-off (no job to pass it to then): this attempt ends at once.
  [ "$stopping" -eq 0 ] || kill -TERM "$mpirun_pid" 2> /dev/null || true
  (trap '' INT TERM; exec tail -n +1 -s 0.2 -f --pid="$mpirun_pid" "$out") &
  tail_pid=$!
  rc=0
  while true; do  # a trapped signal interrupts wait: wait again until mpirun has ended
    wait "$mpirun_pid" && rc=0 || rc=$?
    kill -0 "$mpirun_pid" 2> /dev/null || break
  done
  wait "$tail_pid" 2> /dev/null || true
  # Its processes are gone: a signal from now on must not reach their pids' next owners.
  rm -f "$run_dir/rank-0.pid"
  mpirun_pid=""
  cat "$out" >> "$run_dir/launch.log"
  stopped=$(grep -o -E "stopped after step [0-9]+ with a checkpoint|--stop-at-step [0-9]+: stopped with a checkpoint" "$out" | tail -n 1 || true)
  if [ "$rc" -eq 0 ]; then
    if [ -n "$stopped" ]; then
      echo "launch: the job $stopped (not the end of training): not restarting; continue with --resume auto"
      exit "${LAUNCH_STOPPED_EXIT:-0}"
    else
      echo "launch: the job ended normally after $attempt restart(s)"
    fi
    exit 0
  fi
  cause=$(cause_of "$out")
  rm -f "$out"
  if [ "$rc" -eq 3 ]; then  # (before a stop: a requeued job would diverge again too)
    echo "launch: exit 3 ($cause): not restarting, the same state would diverge again" >&2
    exit 3
  fi
  if [ "$stopping" -eq 1 ]; then
    # (A stop that reached mpirun before the coordinator: the newest good checkpoint stands.)
    echo "launch: stopped by a signal; the job ended with exit $rc ($cause): not restarting; continue with --resume auto" >&2
    exit "${LAUNCH_STOPPED_EXIT:-$rc}"
  fi
  if [ "$attempt" -ge "$max_restarts" ]; then
    echo "launch: stopping after $attempt restart(s) (--max-restarts $max_restarts); last cause (exit $rc): $cause" >&2
    exit "$rc"
  fi
  ((++attempt))
  echo "launch: restart $attempt of $max_restarts in ${delay} s; the job ended (exit $rc) after $((SECONDS - t0)) s: $cause" >&2
  python3 -c 'import json, sys, time; print(json.dumps({"time": time.time(), "restart": int(sys.argv[1]), "exit": int(sys.argv[2]),
              "seconds": int(sys.argv[3]), "cause": sys.argv[4]}))' "$attempt" "$rc" "$((SECONDS - t0))" "$cause" >> "$run_dir/restarts.jsonl"
  # In the background: a trapped signal interrupts `wait`, not a foreground sleep, and on_signal
  # ends it; a signal that came before (during the lines above) is seen by the test.
  sleep "$delay" &
  sleep_pid=$!
  [ "$stopping" -eq 1 ] || wait $sleep_pid || true
  [ "$stopping" -eq 0 ] || { kill $sleep_pid 2> /dev/null; wait $sleep_pid 2> /dev/null; } || true  # (reaped otherwise)
  sleep_pid=""
  if [ "$stopping" -eq 1 ]; then
    echo "launch: stopped by a signal during the back-off: not restarting; continue with --resume auto" >&2
    exit "${LAUNCH_STOPPED_EXIT:-0}"
  fi
  delay=$((delay * 2 > 60 ? 60 : delay * 2))
  export GDLAM_RESTARTS=$attempt GDLAM_RESTART_CAUSE=$cause
  cmd=("${resumed[@]}")
done
