#!/usr/bin/env bash
# One row of docs/results.md "Making it learn" (issue 10; the protocol of
# shared/notes/learning-diagnostics.md): train the smoke widths for 1500 steps on 96 synthetic
# episodes, evaluate on held-out and OOD episodes, print the table row.
# Usage: scripts/learn_row.sh NAME [--set field=value ...]   (STEPS=1500, LEARN_DIR=/tmp/learn;
#        SYNTH_SET="--set synth.pan_speed=0 ..." changes the world: use a LEARN_DIR of its own)
set -euo pipefail
cd "$(dirname "$0")/.."
W=${LEARN_DIR:-/tmp/learn}; mkdir -p "$W"
G=build/bin/gdlam
F=(--oversubscribe --bind-to none)
[ "$(id -u)" -eq 0 ] && F+=(--allow-run-as-root)
export OMP_WAIT_POLICY=PASSIVE
read -r -a S <<< "${SYNTH_SET:-}"
[ -d "$W"/train ] || $G synth --config configs/smoke.pbtxt --out "$W"/train --set synth.num_episodes=96 "${S[@]}" --log-level warn >/dev/null
[ -d "$W"/held ] || $G synth --config configs/smoke.pbtxt --out "$W"/held --set synth.num_episodes=32 --set synth.seed=2 "${S[@]}" --log-level warn >/dev/null
[ -d "$W"/ood ] || $G synth --config configs/smoke.pbtxt --out "$W"/ood --split ood --set synth.num_episodes=32 --set synth.seed=3 "${S[@]}" --log-level warn >/dev/null
name=$1; shift
steps=${STEPS:-1500}
t0=$(date +%s)
mpirun "${F[@]}" -np 2 $G train --config configs/smoke.pbtxt --set data.path="$W"/train --set train.batch_size=16 --set train.lr=1e-3 \
  --set train.warmup_steps=50 --set train.steps=$steps --set train.checkpoint_every=500 --set train.intra_op_threads=1 \
  --run-dir "$W"/$name "$@" --log-level warn > "$W"/$name.train.log 2>&1
$G eval --checkpoint "$W"/$name --data "$W"/held --ood "$W"/ood --out "$W"/$name-eval --set eval.threads=1 --set eval.num_seeds=1 --log-level warn > "$W"/$name-eval.log 2>&1
python3 - "$W/$name" "$W/$name-eval/report.json" "$name" "$(( $(date +%s) - t0 ))" <<'PY'
import json, sys
run, rep, name, secs = sys.argv[1:]
r = json.load(open(rep))
lines = [json.loads(l) for l in open(run + "/metrics.jsonl")]
def at(step):
    m = lines[min(step, len(lines)) - 1]; return m.get("loss/ge", float("nan"))
last = lines[-1]
inf = r["information"]; c = r["causal"]
kl = [v for k, v in sorted(last.items()) if k.startswith("loss/kl_group")]
print(f"| {name} | {inf['probe_nmse_id']['mean']:.2f} | {inf['ksg']['mean']:.2f} ({inf['control']['ksg']['mean']:.2f}) | "
      f"{c['noise']['diag']['mean']:.2e} / {c['noise']['leakage']['mean']:.2e} | {c['cross_r2']['mean']:.2f} | "
      f"{at(1):.3f} / {at(100):.3f} / {at(500):.3f} / {at(len(lines)):.3f} | {' / '.join(f'{k:.1f}' for k in kl)} | "
      f"{last.get('loss/pixel_mse', float('nan')):.3f} vs {last.get('loss/anchor', float('nan')):.3f} | {secs} s |")
PY
