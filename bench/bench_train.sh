#!/usr/bin/env bash
# Training scaling benchmark (issue 4): samples/s of 1 coordinator + 2 workers over 1 + 1 on the
# smoke config (one thread per worker, same global batch), the share of gradient communication
# hidden behind backward, and the coordinator's CPU use, measured in one run.
# Usage: bench/bench_train.sh [steps=40]
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-40}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
build/bin/gdlam synth --config configs/smoke.pbtxt --out "$work/data" --log-level warn >/dev/null
run() {  # workers -> prints "pairs/s hidden_share coordinator_cpu%"
  local w=$1 dir="$work/w$1"
  WORKERS=$w ./scripts/launch.sh --config configs/smoke.pbtxt --run-dir "$dir" --set data.path="$work/data" \
    --set train.steps="$steps" --set train.checkpoint_every=100000 --set train.intra_op_threads=1 --set train.bucket_mb="${BUCKET_MB:-25}" --log-level info \
    > "$dir.log" 2>&1
  # Steady state: skip the first 5 steps (allocation, warm-up).
  awk -v skip=5 'NR > skip {
      match($0, /"pairs_per_s": [0-9.e+-]+/); p = substr($0, RSTART + 15, RLENGTH - 15);
      match($0, /"time\/comm_exposed_s": [0-9.e+-]+/); e = substr($0, RSTART + 23, RLENGTH - 23);
      match($0, /"time\/comm_total_s": [0-9.e+-]+/); t = substr($0, RSTART + 21, RLENGTH - 21);
      match($0, /"time\/forward_s": [0-9.e+-]+/); f = substr($0, RSTART + 18, RLENGTH - 18);
      match($0, /"time\/backward_s": [0-9.e+-]+/); b = substr($0, RSTART + 19, RLENGTH - 19);
      match($0, /"time\/optimizer_s": [0-9.e+-]+/); o = substr($0, RSTART + 20, RLENGTH - 20);
      match($0, /"time\/step_s": [0-9.e+-]+/); st = substr($0, RSTART + 15, RLENGTH - 15);
      n++; ps += p; es += e; ts += t; fs += f; bs += b; os += o; sts += st }
    END { printf "%.2f %.3f", ps / n, (ts > 0 ? 1 - es / ts : 0);
          printf "  (per step ms: step %.1f, forward %.1f, backward %.1f, exposed comm %.1f, optimizer %.1f)\n",
                 1e3 * sts / n, 1e3 * fs / n, 1e3 * bs / n, 1e3 * es / n, 1e3 * os / n > "'"$work"'/w'"$w"'.steps" }' "$dir/metrics.jsonl"
  grep -o 'coordinator CPU .*' "$dir.log" | sed 's/.*: \([0-9.]*\)% of a core/ \1/'
}
read -r p1 h1 c1 <<< "$(run 1)"
read -r p2 h2 c2 <<< "$(run 2)"
eff=$(awk -v a="$p1" -v b="$p2" 'BEGIN { printf "%.1f", 100 * b / (2 * a) }')
echo "1+1 ranks: $p1 pairs/s (coordinator $c1% of a core)$(cat "$work/w1.steps")"
echo "1+2 ranks: $p2 pairs/s (coordinator $c2% of a core)$(cat "$work/w2.steps")"
echo "communication hidden behind backward (1+2): $(awk -v h="$h2" 'BEGIN{printf "%.0f", 100*h}')% of its time"
echo "scaling efficiency (1+2 over 2 x 1+1): $eff%"
