#!/usr/bin/env bash
# Oversubscribed cores (issue 9): wall time of one `gdlam train` (1 + 1 ranks, smoke config)
# alone and beside a second one, with the default threads (0: the free cores, common/threads.h)
# and with one thread per worker; each with libgomp's default wait (threads spin 300000 times
# before they sleep: gdlam's behaviour before issue 9, reproduced with GOMP_SPINCOUNT=300000,
# which libgomp lets win over the policy) and with OMP_WAIT_POLICY=PASSIVE (what launch.sh,
# test.sh and demo.sh set now: no spinning). "Two at once": both started together (the slower
# one, and its time over the time alone); "one 3 s later": the second of two, started while the
# first runs, which the free-core default sees. 2x is fair sharing of busy cores; more is
# threads spinning against each other.
# Usage: bench/bench_threads.sh [steps=150]
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-150}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
flags=(--oversubscribe --bind-to none)
[ "$(id -u)" -eq 0 ] && flags+=(--allow-run-as-root)
build/bin/gdlam synth --config configs/smoke.pbtxt --out "$work/data" --log-level warn >/dev/null
one() {  # NAME POLICY THREADS: one training run; prints its wall seconds
  local dir="$work/$1" t0
  t0=$(date +%s.%N)
  local spin=0
  [ "$2" = spin ] && spin=300000
  OMP_WAIT_POLICY=PASSIVE GOMP_SPINCOUNT=$spin mpirun "${flags[@]}" -x OMP_WAIT_POLICY -x GOMP_SPINCOUNT -np 2 build/bin/gdlam train \
    --config configs/smoke.pbtxt --set data.path="$work/data" --set train.steps="$steps" \
    --set train.checkpoint_every=100000 --set train.intra_op_threads="$3" --run-dir "$dir" --log-level warn \
    > "$dir.log" 2>&1 || { echo "run $1 failed: $(tail -3 "$dir.log")" >&2; exit 1; }
  awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'
}
printf "%-46s %9s %14s %17s\n" "setting" "alone (s)" "two at once" "one 3 s later"
for policy in spin PASSIVE; do
  for threads in 0 1; do
    name="threads=${threads/#0/default (0)}, $([ "$policy" = spin ] && echo "spin, then sleep (before)" || echo "PASSIVE (now)")"
    alone=$(one "a$threads$policy" "$policy" "$threads")
    one "b$threads$policy" "$policy" "$threads" > "$work/b.t" &
    pair=$(one "c$threads$policy" "$policy" "$threads")
    wait
    pair=$(awk -v x="$pair" -v y="$(cat "$work/b.t")" 'BEGIN { printf "%.1f", (x > y ? x : y) }')
    # The free-core default at work: the second job starts into a machine the first keeps busy.
    one "d$threads$policy" "$policy" "$threads" > /dev/null &
    sleep 3
    late=$(one "e$threads$policy" "$policy" "$threads")
    wait
    printf "%-46s %9s %8s %4.1fx %11s %4.1fx\n" "$name" "$alone" "$pair" "$(awk -v a="$alone" -v p="$pair" 'BEGIN { print p / a }')" \
      "$late" "$(awk -v a="$alone" -v p="$late" 'BEGIN { print p / a }')"
  done
done
