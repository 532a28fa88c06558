#!/usr/bin/env bash
# Evaluation benchmark (issue 5): the full `gdlam eval` of the smoke model on 5,000 held-out
# probing pairs (Appendix A), 5,000 MI / probe pairs (Appendix B) and 500 causal pairs (Appendix
# H), with the estimator settings of configs/smoke.pbtxt; prints the time of each metric from
# report.json. Target: under 5 minutes on this 2-core machine.
# Usage: bench/bench_eval.sh [ranks=1]   (ranks > 1: mpirun, pairs split over the ranks)
set -euo pipefail
cd "$(dirname "$0")/.."
ranks=${1:-1}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
gdlam=build/bin/gdlam
cfg=(--config configs/smoke.pbtxt --set data.path="$work/train")
$gdlam synth "${cfg[@]}" --out "$work/train" --log-level warn >/dev/null
WORKERS=2 ./scripts/launch.sh "${cfg[@]}" --run-dir "$work/run" --log-level warn >/dev/null
# 230 held-out episodes of 48 frames at stride 2: 10,580 pairs, enough for disjoint sets.
$gdlam synth "${cfg[@]}" --out "$work/heldout" --set synth.seed=7 --set synth.num_episodes=230 --log-level warn >/dev/null
$gdlam synth "${cfg[@]}" --out "$work/ood" --split ood --set synth.num_episodes=110 --log-level warn >/dev/null
eval_args=(eval --checkpoint "$work/run" --data "$work/heldout" --ood "$work/ood" --out "$work/eval"
           --config configs/smoke.pbtxt --set eval.probe_pairs=5000 --set eval.mi_pairs=5000 --set eval.causal_pairs=500
           --log-level warn)
start=$(date +%s.%N)
if [ "$ranks" -gt 1 ]; then
  flags=(--oversubscribe --bind-to none)
  [ "$(id -u)" -eq 0 ] && flags+=(--allow-run-as-root)
  mpirun "${flags[@]}" -np "$ranks" $gdlam "${eval_args[@]}" > "$work/eval.log"
else
  $gdlam "${eval_args[@]}" > "$work/eval.log"
fi
end=$(date +%s.%N)
python3 - "$work/eval/report.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
print("held-out pairs:", r["sets"])
for k, v in sorted(r["timings_s"].items(), key=lambda kv: -kv[1]):
    print(f"  {k:45s} {v:8.1f} s")
PY
awk -v a="$start" -v b="$end" -v r="$ranks" 'BEGIN { printf "gdlam eval wall time (%d rank(s)): %.1f s (target 300 s)\n", r, b - a }'
