#!/usr/bin/env bash
# The study of issue 10 (docs/results.md "The study"): every variant of configs/study/ trained
# and evaluated with the same budget, two runs at a time on two cores, one thread each; then the
# tables rebuilt from the saved reports.
#
#   scripts/study.sh                 run what is missing, then rebuild the tables
#   scripts/study.sh --tables-only   rebuild docs/study/tables.md from the saved reports
#   scripts/study.sh --only n4,n1    these variants only
#   scripts/study.sh --over-training n4
#                                    evaluate every kept checkpoint of these variants' runs
#                                    (no training) into <variant>/seed<k>/over_training/, then
#                                    the tables, which add probe NMSE and Diag/Leakage per step
#
# Resumable: a run whose report exists is skipped, an interrupted one continues from its newest
# good checkpoint (--resume auto), so the study can span several sittings. Reports (report.json,
# report.md, pictures) go to $STUDY_OUT/<variant>/seed<k>/ (default docs/study), runs and data to
# $STUDY_RUNS (default runs/study). For the CI miniature: STUDY_SET="--set train.steps=6 ..." applies
# to every training run, STUDY_EVAL_SET to every eval, STUDY_CEILING_SET to the supervised
# ceiling (`gdlam inverse-dynamics`), STUDY_CEILING_SYNTH_SET to its data set's `gdlam synth`
# (after STUDY_SYNTH_SET), STUDY_SYNTH_SET to the four data sets' `gdlam synth`
# (e.g. "--set synth.fixed_regions=true": a world variant, with its own STUDY_RUNS and
# STUDY_OUT), STUDY_SEEDS=1 gives every variant one
# seed; STUDY_JOBS runs at a time (default 2), GDLAM the binary (default build/bin/gdlam).
set -euo pipefail
cd "$(dirname "$0")/.."
G=${GDLAM:-build/bin/gdlam}
OUT=${STUDY_OUT:-docs/study}
RUNS=${STUDY_RUNS:-runs/study}
JOBS=${STUDY_JOBS:-2}
read -r -a EXTRA <<< "${STUDY_SET:-}"
read -r -a EVAL_EXTRA <<< "${STUDY_EVAL_SET:-}"
read -r -a CEILING_EXTRA <<< "${STUDY_CEILING_SET:-}"
read -r -a SYNTH_EXTRA <<< "${STUDY_SYNTH_SET:-}"
read -r -a CEILING_SYNTH_EXTRA <<< "${STUDY_CEILING_SYNTH_SET:-}"
# supervised-ceiling is no variant: `gdlam inverse-dynamics` on the same data, a row of the
# information tables (how much of the action the frames show).
# The baselines (other model families, Table 1) have their configs in configs/study/baselines/.
VARIANTS=(n4 n1 n1-wide univla dreamdojo moto lapa n2 n8 shared-bottleneck uniform-gate nonzero-gate-init no-mx no-gs no-ge no-orth no-static
          no-antileak weights-x0.5 weights-x2 supervised-ceiling)
tables_only=0 over=0
while [ $# -gt 0 ]; do
  case $1 in
    --tables-only) tables_only=1 ;;
    --only) shift; IFS=, read -r -a VARIANTS <<< "$1" ;;
    --over-training) shift; over=1; IFS=, read -r -a VARIANTS <<< "$1" ;;
    *) echo "study.sh: unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
  shift
done
config_of() {  # VARIANT -> its config file
  if [ -f configs/study/$1.pbtxt ]; then echo configs/study/$1.pbtxt; else echo configs/study/baselines/$1.pbtxt; fi
}
for v in "${VARIANTS[@]}"; do
  [ "$v" = supervised-ceiling ] || [ -f "$(config_of "$v")" ] ||
    { echo "study.sh: no configs/study/$v.pbtxt or configs/study/baselines/$v.pbtxt" >&2; exit 2; }
done
[ -x $G ] || { echo "study.sh: $G not built (./scripts/build.sh)" >&2; exit 2; }
seeds() {
  if [ -n "${STUDY_SEEDS:-}" ]; then seq 1 "$STUDY_SEEDS"; return; fi
  case $1 in n4 | n1 | n1-wide | univla | dreamdojo | moto | lapa) echo 1 2 3 ;; *) echo 1 ;; esac
}
export OMP_WAIT_POLICY=PASSIVE
F=(--oversubscribe --bind-to none)
[ "$(id -u)" -eq 0 ] && F+=(--allow-run-as-root)

one() {  # VARIANT SEED: train (or continue) and evaluate one run
  local v=$1 k=$2 out=$OUT/$1/seed$2 run=$RUNS/$1/seed$2
  [ -f "$out/report.json" ] && { echo "study: $v seed $k: done, skipped"; return 0; }
  mkdir -p "$run" "$(dirname "$out")"
  local t0=$SECONDS
  mpirun "${F[@]}" -np 2 $G train --config "$(config_of "$v")" --set data.path="$RUNS/data/train" \
    --set train.seed="$k" "${EXTRA[@]}" --run-dir "$run" --resume auto --log-level warn > "$run/train.log" 2>&1 ||
    { echo "study: $v seed $k: training failed, see $run/train.log" >&2; return 1; }
  rm -rf "$out.partial"
  $G eval --checkpoint "$run" --data "$RUNS/data/held" --ood "$RUNS/data/ood" --out "$out.partial" --name "$v" \
    "${EVAL_EXTRA[@]}" --log-level warn > "$run/eval.log" 2>&1 || { echo "study: $v seed $k: eval failed, see $run/eval.log" >&2; return 1; }
  cp "$run/config.pbtxt" "$out.partial/config.pbtxt"
  rm -rf "$out" && mv "$out.partial" "$out"  # the report appears whole or not at all
  echo "study: $v seed $k: $((SECONDS - t0)) s"
}

# The supervised ceiling trains on a world of its own: the same causes and look as the training
# data (seed 4), 2,500 episodes of the held-out length (48 frames), so 114,688 of their 117,500
# pairs, of many scenes (on the study's 192 episodes it learns the episodes; on 2,048 it is still
# short of pairs; 16-frame episodes miss the poses of long ones: docs/results.md); it is scored on
# the same held-out data. The keypoint-motion network with GroupNorm, a 512-unit head and the rate
# along a half cosine over 12,000 steps: the one that read the most, and the first to read every
# dimension within 0.15 (docs/results.md, "The ceiling on the limited wrist").
CEILING=(--set eval.inverse_dynamics.train_pairs=114688 --set eval.inverse_dynamics.steps=12000
         --set eval.inverse_dynamics.eval_every=250 --set eval.inverse_dynamics.patience=12
         --set eval.inverse_dynamics.keypoint_motion=true --set eval.inverse_dynamics.group_norm=true
         --set eval.inverse_dynamics.hidden=512 --set eval.inverse_dynamics.cosine_lr=true)
ceiling() {  # SEED: the supervised ceiling on the ceiling data, scored on the held-out data
  local k=$1 out=$OUT/supervised-ceiling/seed$1
  [ -f "$out/report.json" ] && { echo "study: supervised-ceiling seed $k: done, skipped"; return 0; }
  mkdir -p "$out"
  local t0=$SECONDS
  # Its state (every validation) survives a killed study: the rerun goes on from it, bit for bit.
  # Its network is kept beside it (--save-net): `inverse-dynamics --net` scores it on other held-out episodes.
  $G inverse-dynamics --config configs/study/base.pbtxt --data "$RUNS/data/ceiling" --held-out "$RUNS/data/held" \
    --set eval.seed="$k" "${CEILING[@]}" "${CEILING_EXTRA[@]}" --out "$out/report.json" --state "$RUNS/ceiling-seed$k.state" \
    --save-net "$RUNS/ceiling-seed$k.pt" \
    --log-level warn >> "$out/ceiling.log" 2>&1 ||
    { echo "study: supervised-ceiling seed $k: failed, see $out/ceiling.log" >&2; return 1; }
  echo "study: supervised-ceiling seed $k: $((SECONDS - t0)) s"
}

# A pool of $JOBS background jobs: spawn CMD... starts one when a slot is free, drain waits for all;
# a failed job sets failed=1.
failed=0 running=0
spawn() {
  if [ $running -ge "$JOBS" ]; then wait -n || failed=1; running=$((running - 1)); fi
  "$@" &
  running=$((running + 1))
}
drain() { while [ $running -gt 0 ]; do wait -n || failed=1; running=$((running - 1)); done; }

one_checkpoint() {  # VARIANT SEED CHECKPOINT: the report of one kept checkpoint (no pictures)
  local out=$OUT/$1/seed$2/over_training/$(basename "$3")
  [ -f "$out/report.json" ] && { echo "study: $1 seed $2 $(basename "$3"): done, skipped"; return 0; }
  rm -rf "$out.partial" && mkdir -p "$(dirname "$out")"
  $G eval --checkpoint "$3" --data "$RUNS/data/held" --ood "$RUNS/data/ood" --out "$out.partial" --name "$1 $(basename "$3")" \
    "${EVAL_EXTRA[@]}" --log-level warn > "$out.log" 2>&1 || { echo "study: eval of $3 failed, see $out.log" >&2; return 1; }
  find "$out.partial" -type f ! -name report.json ! -name report.md -delete  # ~1 MB of pictures and pairs each
  rm -rf "$out" "$out.log" && mv "$out.partial" "$out"
  echo "study: $1 seed $2 $(basename "$3")"
}

if [ $over -eq 1 ]; then
  for v in "${VARIANTS[@]}"; do
    for k in $(seeds "$v"); do
      for c in "$RUNS/$v/seed$k"/step-*; do
        if [ -f "$c/manifest.pb" ]; then spawn one_checkpoint "$v" "$k" "$c"; fi
      done
    done
  done
  drain
  tables_only=1
fi
if [ $tables_only -eq 0 ]; then
  mkdir -p "$RUNS/data"
  base=(--config configs/study/base.pbtxt --log-level warn "${SYNTH_EXTRA[@]}")
  # Each data set is made once, and its `gdlam synth` arguments kept beside it (DIR.args): a set
  # made with other arguments (another STUDY_SYNTH_SET, the ceiling's new size) is made again; a
  # set with no DIR.args is kept as it is (one study.sh did not make: the CI miniature's small
  # data, or a study of before; a ceiling set from before its size changed must be removed by
  # hand). The world is deterministic: the same arguments make the same set byte for byte.
  synth_once() {  # DIR ARGS...
    local dir=$1; shift
    local args="${base[*]} $*"
    if [ -d "$dir" ] && { [ ! -e "$dir.args" ] || [ "$(cat "$dir.args")" = "$args" ]; }; then return 0; fi
    rm -rf "$dir" "$dir.args"
    $G synth "${base[@]}" "$@" --out "$dir" >/dev/null
    echo "$args" > "$dir.args"
  }
  synth_once "$RUNS/data/train"
  synth_once "$RUNS/data/held" --set synth.num_episodes=64 --set synth.seed=2
  synth_once "$RUNS/data/ood" --split ood --set synth.num_episodes=32 --set synth.seed=3
  synth_once "$RUNS/data/ceiling" --set synth.num_episodes=2500 --set synth.episode_length=48 --set synth.seed=4 \
    "${CEILING_SYNTH_EXTRA[@]}"
  for v in "${VARIANTS[@]}"; do
    for k in $(seeds "$v"); do
      if [ "$v" = supervised-ceiling ]; then spawn ceiling "$k"; else spawn one "$v" "$k"; fi
    done
  done
  drain
  [ $failed -eq 0 ] || { echo "study: some runs failed (above); the tables use the reports that exist" >&2; }
fi
$G study-tables --dir "$OUT" --out "$OUT/tables.md"
[ "${failed:-0}" -eq 0 ]
