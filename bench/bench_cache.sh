#!/usr/bin/env bash
# Feature-cache benchmark (issue 11): the training step with data.feature_cache over the step that
# runs the frozen tokenizer, measured in one run on the same tiny synthetic data, beside the
# speedup the FLOP counts predict (gdlam model-info: forward GFLOPs of the tokenizer and of the
# whole model per pair; backward ~ 2x the trainable forward, none for the frozen tokenizer).
# Usage: bench/bench_cache.sh [config=configs/paper.pbtxt] [steps=4]
#   configs/paper.pbtxt: batch 1 per worker, 1 + 1 ranks, ~2 minutes; configs/smoke.pbtxt: seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
config=${1:-configs/paper.pbtxt}
steps=${2:-4}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export OMP_WAIT_POLICY=PASSIVE
F=(--oversubscribe --bind-to none)
[ "$(id -u)" -eq 0 ] && F+=(--allow-run-as-root)
S=(--set synth.num_episodes=2 --set synth.episode_length=6 --set data.episodes_per_file=1 --set data.stride=1)
G=build/bin/gdlam
$G synth --config "$config" "${S[@]}" --out "$work/data" --log-level warn > /dev/null
$G precompute --config "$config" "${S[@]}" --data "$work/data" --out "$work/cache" --batch 4 --log-level warn
for mode in pixels cache; do
  extra=()
  [ $mode = cache ] && extra=(--set data.feature_cache="$work/cache")
  mpirun "${F[@]}" -np 2 $G train --config "$config" "${S[@]}" --set data.path="$work/data" --set train.batch_size=1 \
    --set train.steps="$steps" --set train.warmup_steps=1 --set train.checkpoint_every=100000 --set train.intra_op_threads=2 \
    "${extra[@]}" --run-dir "$work/$mode" --log-level warn
done
info=$($G model-info --config "$config" --runs 1 --log-level warn 2>/dev/null)
python3 - "$work" "$info" <<'EOF'
import json, re, sys
work, info = sys.argv[1], sys.argv[2]
def steps(mode):  # steady state: without the first step (warm-up) and the last (final checkpoint)
    rows = [json.loads(l) for l in open(f'{work}/{mode}/metrics.jsonl') if '"time/step_s"' in l]
    rows = rows[1:-1] or rows
    return sum(r['time/step_s'] for r in rows) / len(rows), sum(r['time/forward_s'] for r in rows) / len(rows)
(p, pf), (c, cf) = steps('pixels'), steps('cache')
tok = float(re.search(r'^tokenizer\s+\S+\s+\S+\s+(\S+)', info, re.M).group(1))
tot = float(re.search(r'^total\s+\S+\s+\S+\s+(\S+)', info, re.M).group(1))
rest = tot - tok
predicted = (tok + 3 * rest) / (3 * rest)
print(f'cache: step {p:.3f} s -> {c:.3f} s (forward {pf:.3f} -> {cf:.3f} s): speedup {p / c:.2f}x; '
      f'FLOPs predict {predicted:.2f}x (tokenizer {tok:.2f} of {tot:.2f} GFLOP forward per pair); '
      f'measured / predicted {(p / c) / predicted:.2f}')
EOF
