#!/usr/bin/env bash
# Integration tests of `gdlam eval` and `gdlam encode` (DESIGN 8), one case per CTest test:
#   eval_tests.sh CASE GDLAM EVAL_CHECK SOURCE_DIR WORK_DIR
# Each case that needs a model trains its own tiny run (6 steps on 1 + 1 ranks, checkpoints at
# steps 3 and 6) on 6 synthetic episodes, and evaluates it with estimators small enough for
# seconds (the `small` settings below).
set -euo pipefail
case=$1 gdlam=$2 check=$3 src=$4 work=$5
source "$(dirname "$(readlink -f "$0")")/mpi_case.sh"
smoke=$src/configs/smoke.pbtxt
small=(--set eval.num_seeds=1 --set eval.probe_pairs=60 --set eval.mi_pairs=60 --set eval.causal_pairs=16
       --set eval.dci.trees=20 --set eval.mine.steps=50 --set eval.ba.steps=50 --set eval.cross_r2.steps=50
       --set eval.swap_partners=1)
synth() { local out=$1; shift; "$gdlam" synth --config "$smoke" --out "$out" --set synth.num_episodes=6 --log-level warn "$@" >/dev/null; }
# data (ID), data-ood, run/ with step-000000003 and step-000000006: copied from
# $GDLAM_EVAL_PREPARED where the suite made them once (the eval_prepare fixture), else made here.
prepare() {
  if [ -n "${GDLAM_EVAL_PREPARED:-}" ] && [ -f "$GDLAM_EVAL_PREPARED/done" ]; then
    cp -r "$GDLAM_EVAL_PREPARED"/{data,data-ood,run} .
    echo "prepared: copied from $GDLAM_EVAL_PREPARED"
    return
  fi
  make_run
}
make_run() {
  echo "preparing: 6 ID and 6 OOD episodes, 6 training steps on 1 + 1 ranks"
  synth data
  synth data-ood --split ood
  mpirun "${flags[@]}" -np 2 "$gdlam" train --config "$smoke" --set data.path="$work/data" --set train.steps=6 \
    --set train.checkpoint_every=3 --run-dir run --log-level warn
}
# eval / encode with the small settings; the report goes to LOG (it is also printed as markdown).
ev() {
  local log=$1 rc=0; shift
  "$gdlam" eval "$@" "${small[@]}" --log-level warn > "$log" 2>&1 || rc=$?
  [ $rc -eq 0 ] || fail "eval $* (exit $rc): $(cat "$log")"
}
ev_mpi() {
  local log=$1 rc=0; shift
  mpirun "${flags[@]}" -np 2 "$gdlam" eval "$@" "${small[@]}" --log-level warn > "$log" 2>&1 || rc=$?
  [ $rc -eq 0 ] || fail "mpirun eval $* (exit $rc): $(cat "$log")"
}
flip() {  # flip one bit of the byte in the middle of FILE
  local off=$(( $(stat -c %s "$1") / 2 ))
  printf "$(printf '\\x%02x' $(( ( $(od -An -tu1 -j $off -N1 "$1") ^ 1 ) )))" | dd of="$1" bs=1 seek=$off conv=notrunc status=none
}
png() { for f; do [ "$(head -c 8 "$f" | od -An -tx1 | tr -d ' \n')" = 89504e470d0a1a0a ] || fail "$f is not a PNG"; done; }
# reject WHAT PATTERN OUT CMD...: CMD prints exactly one line, "gdlam: error: ..." matching
# PATTERN, exits 1 (2 is an internal error, anything else a crash) and writes no report to OUT.
reject() {
  local what=$1 pattern=$2 out=$3 msg rc; shift 3
  set +e
  msg=$("$@" 2>&1)
  rc=$?
  set -e
  [ $rc -eq 1 ] || fail "$what: exit $rc, expected 1: $msg"
  [ "$(printf '%s\n' "$msg" | wc -l)" -eq 1 ] && [[ $msg == "gdlam: error: "* ]] || fail "$what: expected one error line: $msg"
  printf '%s\n' "$msg" | grep -q -- "$pattern" || fail "$what: the message does not match '$pattern': $msg"
  [ ! -e "$out/report.json" ] && [ ! -e "$out/report.md" ] || fail "$what: a report was written to $out"
  echo "$what: $msg"
}
# par CMD...: runs CMD in the background, at most two at once; par_wait: waits for the rest. A
# failing CMD (its FAIL line above) fails the test.
par_pids=()
par_wait1() { wait "${par_pids[0]}" || fail "a case run in parallel failed (its FAIL line is above)"; par_pids=("${par_pids[@]:1}"); }
par() { "$@" & par_pids+=($!); [ ${#par_pids[@]} -lt 2 ] || par_wait1; }
par_wait() { while [ ${#par_pids[@]} -gt 0 ]; do par_wait1; done; }
# Headerless CSVs: 600 samples of 4 code units in two groups, factor 0 from group 0's units and
# factor 1 from group 1's, so the groups are modular by construction.
codes_csv() {
  awk -v seed="$1" 'BEGIN { srand(seed); for (i = 0; i < 600; ++i) {
    u0 = rand(); u1 = rand(); u2 = rand(); u3 = rand();
    printf "%.6f,%.6f,%.6f,%.6f\n", u0, u1, u2, u3 > "codes.csv";
    printf "%.6f,%.6f\n", u0 + u1, u2 - u3 > "factors.csv" } }'
}

case $case in
_prepare)  # the suite's fixture: one prepared run for every case
  make_run
  touch done
  ;;
checkpoint)  # a run directory, its latest and one checkpoint: report.json, report.md, pictures, sets
  prepare
  ev log --checkpoint run --data data --ood data-ood --out ev
  r=ev/report.json
  for set in net_action synthetic_factors; do
    "$check" stat $r disentanglement.$set.modularity_group disentanglement.$set.mig disentanglement.$set.dci_d_group
  done
  "$check" stat $r information.ksg information.mine information.ba information.control.ksg information.control.mine \
    information.control.ba information.control.probe_nmse information.probe_nmse_id information.probe_nmse_ood \
    information.probe_gap causal.noise.diag causal.noise.leakage causal.resample.diag causal.resample.leakage \
    causal.swap.diag causal.swap.leakage causal.cross_r2
  "$check" has $r information.code_entropy.mean_unit_bits information.code_entropy.joint_bits causal.swap_max_diff \
    fidelity.tokenizer_mse fidelity.tokenizer_cos fidelity.latent_mse fidelity.latent_cos timings_s.total skipped
  [ "$("$check" get $r fidelity.pairs)" = 16.0 ] || fail "fidelity over $("$check" get $r fidelity.pairs) pairs, expected 16"
  for m in noise resample swap; do "$check" matrix $r causal.$m.matrix 4; done
  "$check" range $r gate_leakage 0 1
  "$check" range $r causal.swap_max_diff 0 1e9
  [ "$("$check" get $r causal.half_split)" = false ] || fail "half_split for a 4-group model"
  [ "$("$check" get $r source.step)" = 6 ] || fail "run dir: evaluated step $("$check" get $r source.step), expected 6"
  [ "$("$check" get $r skipped)" = "[]" ] || fail "skipped on synthetic data: $("$check" get $r skipped)"
  for h in Modularity MI-KSG Diag. "Tokenizer MSE"; do grep -qF "$h" ev/report.md || fail "report.md lacks '$h'"; done
  png ev/{response_matrix,swap_matrix,gates,gates_over_training,probe_id_ood,loss_curves}.png
  for f in pairs_probe.csv pairs_mi.csv pairs_causal.csv; do [ -s ev/$f ] || fail "no ev/$f"; done
  [ "$(wc -l < ev/pairs_probe.csv)" = 60 ] && [ "$(wc -l < ev/pairs_mi.csv)" = 60 ] && [ "$(wc -l < ev/pairs_causal.csv)" = 16 ] \
    || fail "pair sets of $(wc -l < ev/pairs_probe.csv), $(wc -l < ev/pairs_mi.csv), $(wc -l < ev/pairs_causal.csv) rows"
  [ "$(sort -u ev/pairs_*.csv | wc -l)" = 136 ] || fail "the probe, MI and causal pair sets overlap"
  "$check" npy ev/mi_split.npy 60 2
  "$check" npy ev/probe_train_mask.npy 60 1
  ev log2 --checkpoint run/latest --data data --out ev-latest
  [ "$("$check" get ev-latest/report.json source.step)" = 6 ] || fail "run/latest is not step 6"
  [ ! -e ev-latest/gates_over_training.png ] || fail "gates over training drawn for a single checkpoint"
  "$check" same $r ev-latest/report.json 0 disentanglement causal.noise fidelity gate_leakage
  ev log3 --checkpoint run/step-000000003 --data data --out ev-3
  [ "$("$check" get ev-3/report.json source.step)" = 3 ] || fail "step-000000003 evaluated step $("$check" get ev-3/report.json source.step)"
  png ev-3/{response_matrix,gates}.png
  ;;
mpi)  # 2 ranks give the one-process report and export
  prepare
  ev one.log --checkpoint run --data data --ood data-ood --out one --set eval.threads=1
  ev_mpi two.log --checkpoint run --data data --ood data-ood --out two --set eval.threads=1
  # Bitwise (DESIGN 8, issue 9): ranks take whole batches, so every batch holds the pairs it holds
  # on one process and gives the same bits (a matmul's rounding depends on its shapes); causal
  # sums add per batch, then over batches in order. One LibTorch thread in both (eval.threads),
  # so the estimators fitted on rank 0 take the same float path too.
  "$check" same one/report.json two/report.json 0 disentanglement information causal fidelity gate_leakage
  "$check" same one/report.json two/report.json 0 sets source
  for f in pairs_probe.csv pairs_mi.csv pairs_causal.csv; do cmp one/$f two/$f || fail "$f differs under MPI"; done
  png two/{response_matrix,gates,gates_over_training}.png
  "$gdlam" encode --checkpoint run --data data --out one.h5 --log-level warn >/dev/null
  mpirun "${flags[@]}" -np 2 "$gdlam" encode --checkpoint run --data data --out two.h5 --log-level warn >/dev/null
  "$check" encode two.h5 data
  "$check" same-h5 one.h5 two.h5 0
  # 3 ranks, and a batch size that leaves a short last batch: still the one-process export.
  mpirun "${flags[@]}" -np 3 "$gdlam" encode --checkpoint run --data data --out three.h5 --batch-size 7 --log-level warn >/dev/null
  "$gdlam" encode --checkpoint run --data data --out one7.h5 --batch-size 7 --log-level warn >/dev/null
  "$check" same-h5 one7.h5 three.h5 0
  ;;
codes)  # codes from another system: CSV, NPY; groups given or one group (half split for Cross-R^2)
  codes_csv 1
  ev log --codes codes.csv --factors factors.csv --groups 2,2 --out evc --config "$smoke"
  r=evc/report.json
  "$check" stat $r disentanglement.factors.modularity_group disentanglement.factors.mig disentanglement.factors.dci_d_group \
    information.ksg information.mine information.ba information.control.ksg information.probe_nmse_id causal.cross_r2
  "$check" has $r information.code_entropy.joint_bits timings_s.total
  "$check" skipped $r "response matrix"
  "$check" range $r disentanglement.factors.modularity_group.mean 0.5 1
  [ "$("$check" get $r causal.half_split)" = false ] || fail "half_split with --groups 2,2"
  [ "$("$check" get $r source.groups)" = "[2,2]" ] || fail "groups $("$check" get $r source.groups)"
  for h in Modularity MI-KSG; do grep -qF "$h" evc/report.md || fail "evc/report.md lacks '$h'"; done
  # Before it starts, eval says what it will run and how long each phase takes (issue 9).
  "$gdlam" eval --codes codes.csv --factors factors.csv --groups 2,2 --out evp --config "$smoke" "${small[@]}" \
    --log-level info > plan.log 2>&1 || fail "eval at --log-level info: $(tail -3 plan.log)"
  for p in "eval: plan" "eval:   DCI" "eval:   KSG" "eval:   MINE" "eval:   Barber-Agakov" "eval:   Cross-R^2" "eval:   total"; do
    grep -qF "$p" plan.log || fail "no '$p' in the plan: $(head -12 plan.log)"
  done
  [ "$(grep -n 'eval:   total' plan.log | cut -d: -f1)" -lt "$(grep -n 'eval: DCI (factors) \.\.\.' plan.log | cut -d: -f1)" ] \
    || fail "the plan is not printed before the work: $(head -12 plan.log)"
  ev log1 --codes codes.csv --factors factors.csv --out evc1 --config "$smoke"
  [ "$("$check" get evc1/report.json causal.half_split)" = true ] || fail "no half split with one group"
  [ "$("$check" get evc1/report.json source.groups)" = "[4]" ] || fail "groups $("$check" get evc1/report.json source.groups)"
  "$check" stat evc1/report.json causal.cross_r2 disentanglement.factors.mig
  # The same numbers as .npy (float32, written with Python's standard library only).
  command -v python3 >/dev/null || { echo "PASS: $case (no python3: .npy codes not tried)"; exit 0; }
  python3 - <<'EOF'
import struct
def npy(csv, out):
    rows = [[float(x) for x in line.split(",")] for line in open(csv) if line.strip()]
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (%d, %d), }" % (len(rows), len(rows[0]))
    header += " " * (63 - (10 + len(header)) % 64) + "\n"
    with open(out, "wb") as f:
        f.write(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode())
        for r in rows: f.write(struct.pack("<%df" % len(r), *r))
npy("codes.csv", "codes.npy")
npy("factors.csv", "factors.npy")
EOF
  ev logn --codes codes.npy --factors factors.npy --groups 2,2 --out evn --config "$smoke"
  "$check" same $r evn/report.json 1e-6 disentanglement.factors.modularity_group disentanglement.factors.mig \
    information.code_entropy
  ;;
encode)  # the export's layout, attributes and determinism; read back as an HDF5 --codes file
  prepare
  "$gdlam" encode --checkpoint run --data data --out enc.h5 --log-level warn > log || fail "$(cat log)"
  "$check" encode enc.h5 data
  [ "$("$check" attr enc.h5 stride)" = 2 ] && [ "$("$check" attr enc.h5 num_groups)" = 4 ] || fail "stride or num_groups"
  [ "$("$check" attr enc.h5 units_per_group)" = 32 ] || fail "units_per_group $("$check" attr enc.h5 units_per_group)"
  [ "$("$check" attr enc.h5 checkpoint_step)" = 6 ] || fail "checkpoint_step $("$check" attr enc.h5 checkpoint_step)"
  grep -q "276 pairs of 6 episodes" log || fail "expected 6 x (48 - 2) = 276 pairs: $(cat log)"
  "$gdlam" encode --checkpoint run/latest --data data --out again.h5 --log-level warn >/dev/null
  "$check" same-h5 enc.h5 again.h5 0
  # Another batching changes the float rounding of the forward only (6e-7 here); the posterior
  # samples are keyed by pair, so they do not move more than that.
  "$gdlam" encode --checkpoint run --data data --out batch7.h5 --batch-size 7 --log-level warn >/dev/null
  "$check" same-h5 enc.h5 batch7.h5 1e-5
  "$gdlam" encode --checkpoint run/step-000000003 --data data-ood --out ood.h5 --log-level warn >/dev/null
  "$check" encode ood.h5 data-ood
  [ "$("$check" attr ood.h5 checkpoint_step)" = 3 ] || fail "step-000000003 exported step $("$check" attr ood.h5 checkpoint_step)"
  ev logc --codes enc.h5 --codes-key pooled --factors enc.h5 --factors-key net_action --groups 32,32,32,32 --out evh \
    --config "$smoke"
  "$check" stat evh/report.json disentanglement.factors.modularity_group information.ksg causal.cross_r2
  [ "$("$check" get evh/report.json sets.probe)" = 276 ] || fail "HDF5 codes: $("$check" get evh/report.json sets.probe) rows"
  ;;
badinput)  # one clear error each, never a crash or a report; data without actions is scored without MI
  prepare
  e=("$gdlam" eval --log-level warn)
  ck=(--checkpoint run --data data "${small[@]}")
  # The inputs first; then the rejections, two at a time (the test runs alone, on 2 cores).
  sed 's/num_groups: 4/num_groups: 2/' "$smoke" > two-groups.pbtxt
  touch a-file
  cp -r run/step-000000006 flipped
  flip flipped/model.h5
  synth px32 --set data.image_size=32
  synth tiny --set synth.num_episodes=1 --set synth.episode_length=3
  codes_csv 2
  printf '1,2,3\n4,5\n' > ragged.csv
  head -n 100 factors.csv > short.csv
  "$gdlam" encode --checkpoint run --data data --out enc.h5 --log-level warn >/dev/null
  par reject "other model config" "its model differs" out1-1 "${e[@]}" "${ck[@]}" --config two-groups.pbtxt --out out1-1
  par reject "paper config" "its model differs" out1-2 "${e[@]}" "${ck[@]}" --config "$src/configs/paper.pbtxt" --out out1-2
  par reject "model override" "only eval.\\* fields" out1-3 "${e[@]}" "${ck[@]}" --set model.num_groups=2 --out out1-3
  par reject "unknown device" "--device 'tpu'" out1-4 "${e[@]}" "${ck[@]}" --device tpu --out out1-4
  par reject "--out names a file" "exists and is not a directory" a-file "${e[@]}" "${ck[@]}" --out a-file
  par reject "missing checkpoint" "no-such-run" out2-6 "${e[@]}" --checkpoint no-such-run --data data --out out2-6
  par reject "missing data" "no-such-data" out2-7 "${e[@]}" --checkpoint run --data no-such-data --out out2-7
  par reject "damaged checkpoint" "flipped.*model.h5" out3-8 "${e[@]}" --checkpoint flipped --data data "${small[@]}" --out out3-8
  par reject "damaged checkpoint (encode)" "flipped.*model.h5" . "$gdlam" encode --checkpoint flipped --data data --out x.h5 --log-level warn
  par reject "32 px data" "32x32.*64x64" out4-10 "${e[@]}" --checkpoint run --data px32 "${small[@]}" --out out4-10
  par reject "32 px data (encode)" "32x32.*64x64" . "$gdlam" encode --checkpoint run --data px32 --out y.h5 --log-level warn
  par reject "too few pairs" "too few" out5-12 "${e[@]}" --checkpoint run --data tiny "${small[@]}" --out out5-12
  par reject "ragged CSV" "ragged.csv: line 2 has 2 columns, but line 1 has 3" out6-13 "${e[@]}" --codes ragged.csv \
    --factors factors.csv --out out6-13
  par reject "row counts" "600 rows but --factors short.csv has 100" out7-14 "${e[@]}" --codes codes.csv --factors short.csv --out out7-14
  par reject "groups" "sum to 5, but the code has C = 4" out8-15 "${e[@]}" --codes codes.csv --factors factors.csv --groups 2,3 \
    --out out8-15
  par reject "both forms" "exactly one of --checkpoint and --codes" out9-16 "${e[@]}" --checkpoint run --data data --codes codes.csv \
    --factors factors.csv --out out9-16
  par reject "no form" "exactly one of --checkpoint and --codes" out9-17 "${e[@]}" --data data --out out9-17
  par reject "codes without factors" "needs --factors" out9-18 "${e[@]}" --codes codes.csv --out out9-18
  par reject "HDF5 codes without a key" "no dataset key given.*pooled \[276, 128\]" out9-19 "${e[@]}" --codes enc.h5 \
    --factors enc.h5 --out out9-19
  par reject "HDF5 codes, no such key" "no dataset 'latents'" out9-20 "${e[@]}" --codes enc.h5 --codes-key latents \
    --factors enc.h5 --factors-key net_action --out out9-20
  par_wait
  [ ! -e x.h5 ] || fail "encode wrote x.h5 from a damaged checkpoint"
  [ ! -e y.h5 ] || fail "encode wrote y.h5 from 32 px data"
  # Under mpirun a bad input ends every rank with the message, no hang.
  set +e
  msg=$(timeout 120 mpirun "${flags[@]}" -np 2 "$gdlam" eval --checkpoint run --data px32 --out out10 --log-level warn 2>&1)
  rc=$?
  set -e
  [ $rc -ne 0 ] && [ $rc -ne 124 ] || fail "mpirun eval on 32 px data: exit $rc: $msg"
  [ "$(printf '%s\n' "$msg" | grep -c '^gdlam: error: .*32x32')" -ge 1 ] || fail "mpirun eval on 32 px data: $msg"
  [ ! -e out10/report.json ] || fail "mpirun eval on 32 px data wrote a report"
  # A dataset without actions (a video ingested without its sidecar) is scored without them.
  mkdir video
  synth video-src --video video/clip.mp4 --video-episodes 2
  rm video/clip.actions.csv
  "$gdlam" ingest --config "$smoke" --out noact video/clip.mp4 --log-level warn >/dev/null
  ev log --checkpoint run --data noact --out evna
  "$gdlam" encode --checkpoint run --data noact --out noact.h5 --log-level warn >/dev/null
  "$check" encode noact.h5 noact
  r=evna/report.json
  "$check" skipped $r MI probe
  "$check" skipped $r "gate leakage"
  grep -q "holds no actions" $r || fail "the reason for skipping MI does not say the data hold no actions"
  "$check" has $r causal.noise.matrix fidelity.tokenizer_mse
  ! "$check" has $r information 2>/dev/null || fail "information computed without actions"
  png evna/{response_matrix,swap_matrix,gates}.png
  # The supervised ceiling needs actions on both sides.
  reject "inverse dynamics without actions" "noact: the dataset has no actions" none "$gdlam" inverse-dynamics \
    --config "$smoke" --data noact --held-out data --log-level warn
  # --set may change the eval section only: the model is the checkpoint's.
  reject "--set model.num_groups" "model.num_groups" out11 "${e[@]}" "${ck[@]}" --set model.num_groups=2 --out out11
  reject "--set data.image_size" "data.image_size" out11 "${e[@]}" --checkpoint run --data px32 "${small[@]}" \
    --set data.image_size=32 --out out11
  touch a-file
  reject "--out is a file" "a-file" a-file "${e[@]}" --codes codes.csv --factors factors.csv --out a-file
  reject "--out is a file (checkpoint)" "a-file" a-file "${e[@]}" "${ck[@]}" --out a-file
  ;;
diagnose)  # gdlam diagnose (issue 10): every number, its references, an oracle run, bad input
  prepare
  "$gdlam" diagnose --checkpoint run --data data --pairs 64 --batch-size 16 --out d.json --set eval.threads=1 \
    --log-level warn > d.log 2>&1 || fail "diagnose: $(cat d.log)"
  for h in "token space" "pixels (MSE)" "gap closed" "gradient on the code" "linear probe NMSE" "mean gate"; do
    grep -qF "$h" d.log || fail "diagnose output lacks '$h': $(cat d.log)"
  done
  [ "$("$check" get d.json pairs)" = 64.0 ] || fail "diagnose measured $("$check" get d.json pairs) pairs, expected 64"
  for k in latent/copy latent/pred latent/pred_other_code pixel/copy pixel/floor pixel/pred pixel/anchor grad/rec; do
    "$check" range d.json $k 1e-12 1e3
  done
  "$check" range d.json latent/action_effect 0 1e3
  "$check" range d.json grad/regularisers 0 1e3
  "$check" range d.json latent/token_variance 1e-9 1
  "$check" has d.json code/spread gate_mean probe/code.nmse probe/token_difference.nmse_per_dim \
    probe/frozen_token_difference.nmse latent/group_effect0 latent/group_effect3
  # The same pairs, batched otherwise: the same numbers up to float rounding of the batch shape.
  "$gdlam" diagnose --checkpoint run --data data --pairs 64 --batch-size 32 --out d32.json --set eval.threads=1 \
    --log-level warn > d32.log 2>&1 || fail "diagnose --batch-size 32: $(cat d32.log)"
  "$check" same d.json d32.json 1e-4 latent/copy pixel/copy pixel/floor
  # Oracle: the predictor trained on the true factors is measured with them.
  mpirun "${flags[@]}" -np 2 "$gdlam" train --config "$smoke" --set data.path="$work/data" --set train.steps=4 \
    --set train.checkpoint_every=4 --set train.oracle_code=FACTORS --run-dir oracle --log-level warn
  grep -q '"diag/code_spread"' oracle/metrics.jsonl || fail "no diag/code_spread in the oracle run's metrics"
  "$gdlam" diagnose --checkpoint oracle --data data --pairs 32 --out o.json --log-level warn > o.log 2>&1 || fail "oracle diagnose: $(cat o.log)"
  "$check" range o.json code/mu_norm 0 1e6
  # The supervised ceiling (gdlam inverse-dynamics): trained on data, scored on the OOD episodes.
  id=eval.inverse_dynamics
  idc=("$gdlam" inverse-dynamics --config "$smoke" --data data --held-out data-ood --log-level warn
       --set $id.steps=30 --set $id.eval_every=10 --set $id.train_pairs=96 --set $id.test_pairs=32 --set $id.width=4
       --set $id.hidden=16 --set eval.threads=1)
  "${idc[@]}" --out id.json --save-net id.pt > id.log 2>&1 || fail "inverse-dynamics: $(cat id.log)"
  # Its saved network scored on the same held-out episodes: the fit's test numbers, without a fit.
  "$gdlam" inverse-dynamics --net id.pt --held-out data-ood --set eval.threads=1 --out idnet.json > idnet.log 2>&1 ||
    fail "inverse-dynamics --net: $(cat idnet.log)"
  python3 -c 'import json, sys; a, b = (json.load(open(f)) for f in sys.argv[1:]); sys.exit(any(a[k] != b[k] for k in ("nmse_per_dim", "nmse", "nmse_per_dim_se", "test_episodes", "config")))' \
    id.json idnet.json || fail "the saved network scores other numbers than its fit: $(cat idnet.log)"
  reject "--net beside a fit's options" "belong to a fit" none "$gdlam" inverse-dynamics --net id.pt --held-out data-ood --config "$smoke"
  reject "--net with another network" "may change only eval.seed" none "$gdlam" inverse-dynamics --net id.pt --held-out data-ood \
    --set $id.width=8
  reject "--net of a JSON file" "id.json: not a network saved by --save-net" none "$gdlam" inverse-dynamics --net id.json --held-out data-ood
  grep -q "test NMSE" id.log && grep -q "validation pairs. (" id.log && grep -q "standard error over the [0-9]* test episodes" id.log ||
    fail "inverse-dynamics printed no test or validation NMSE, or no standard error: $(cat id.log)"
  # Asked for more pairs than the store has: it says so, naming the store, and uses them all.
  "${idc[@]}" --set $id.train_pairs=100000 --set $id.steps=2 --out id4.json > id4.log 2>&1 || fail "inverse-dynamics: $(cat id4.log)"
  grep -q "data: [0-9]* pairs at stride [0-9]*, fewer than eval.inverse_dynamics.train_pairs (100000)" id4.log ||
    fail "no warning of a store with fewer pairs than asked: $(cat id4.log)"
  "$check" has id.json nmse_per_dim nmse_by_dim.dx nmse_by_dim.gripper information.probe_nmse_id validation_nmse_per_dim validation_nmse \
    nmse_per_dim_se nmse_se test_episodes
  "$check" range id.json nmse 1e-6 100
  "$check" range id.json nmse_se 0 100
  # Stopped after step 15 with its state, run again: the uninterrupted fit's numbers, the state removed.
  "${idc[@]}" --out id2.json --state id.state --stop-at-step 15 > id2.log 2>&1 || fail "inverse-dynamics stop: $(cat id2.log)"
  grep -q "stopped after step 15" id2.log && [ -f id.state ] && [ ! -f id2.json ] || fail "no stop at step 15: $(cat id2.log)"
  "${idc[@]}" --out id2.json --state id.state > id2.log 2>&1 || fail "inverse-dynamics resume: $(cat id2.log)"
  grep -q "resumed after step 15" id2.log && [ ! -f id.state ] || fail "not resumed, or the state kept: $(cat id2.log)"
  python3 -c 'import json, sys; a, b = (json.load(open(f)) for f in sys.argv[1:]); sys.exit(a["nmse_per_dim"] != b["nmse_per_dim"])' \
    id.json id2.json || fail "the resumed fit's NMSE differs from the uninterrupted one's"
  "${idc[@]}" --out id3.json --state id.state --stop-at-step 15 > /dev/null 2>&1
  sum=$(cksum < id.state)
  reject "a state of another fit" "id.state: the saved fit state is of another fit" none "${idc[@]}" --out id3.json \
    --state id.state --set eval.seed=9
  [ ! -e id3.json ] && [ "$(cksum < id.state)" = "$sum" ] || fail "a refused state: a report written or the state changed"
  reject "--stop-at-step without --state" "needs --state" none "${idc[@]}" --out id3.json --stop-at-step 5
  [ ! -e id3.json ] || fail "--stop-at-step without --state wrote a report"
  e=("$gdlam" diagnose --log-level warn)
  reject "missing checkpoint" "no-such-run" none "${e[@]}" --checkpoint no-such-run --data data
  reject "missing data" "no-such-data" none "${e[@]}" --checkpoint run --data no-such-data
  reject "unknown device" "--device 'tpu'" none "${e[@]}" --checkpoint run --data data --device tpu
  ;;
study)  # the CI miniature of scripts/study.sh: every model family, a few steps, tables from the reports
  export GDLAM=$gdlam STUDY_OUT=$work/study STUDY_RUNS=$work/runs STUDY_SEEDS=1 STUDY_EVAL_SET="${small[*]}"
  export STUDY_SET="--set train.steps=6 --set train.checkpoint_every=3"
  for d in train held ood; do  # small data in place of the study's (study.sh keeps a set it did not make)
    synth "$STUDY_RUNS/data/$d" $([ $d = ood ] && echo --split ood) --set synth.seed=$([ $d = held ] && echo 2 || echo 1)
  done
  export STUDY_CEILING_SYNTH_SET="--set synth.num_episodes=6 --set synth.episode_length=16"  # study.sh makes this one, small
  id=eval.inverse_dynamics  # the supervised ceiling, small: one line (study.sh reads the first only)
  export STUDY_CEILING_SET="--set $id.steps=20 --set $id.train_pairs=64 --set $id.test_pairs=32 --set $id.width=4 --set $id.hidden=16 --set $id.eval_every=10 --set $id.patience=2 --set eval.threads=1"
  bash "$src/scripts/study.sh" --only n4,univla,dreamdojo,moto,lapa,supervised-ceiling > study.log 2>&1 || fail "study.sh: $(cat study.log)"
  grep -q '^| supervised-ceiling | 1 |.*[0-9]' "$STUDY_OUT/tables.md" || fail "no supervised-ceiling row in the tables: $(grep -n ceiling "$STUDY_OUT/tables.md")"
  grep -qE '^Every action dimension at most 0.15 \(the frames show each one\): (holds for all 7\.|does not hold for [1-7] of 7: [a-z]+ [0-9])' \
    "$STUDY_OUT/tables.md" || fail "no reading of the ceiling's bar: $(grep -n 'at most 0.15' "$STUDY_OUT/tables.md")"
  for v in n4 univla dreamdojo moto lapa; do
    "$check" stat "$STUDY_OUT/$v/seed1/report.json" information.ksg causal.noise.leakage disentanglement.net_action.dci_d_group
    "$check" has "$STUDY_OUT/$v/seed1/report.json" fidelity.tokenizer_mse
    [ -s "$STUDY_OUT/$v/seed1/config.pbtxt" ] || fail "no config beside $v's report"
    grep -q "^| $v | 1 | [0-9]" "$STUDY_OUT/tables.md" || fail "tables.md has no numbers for $v: $(cat "$STUDY_OUT/tables.md")"
  done
  [ "$("$check" get "$STUDY_OUT/univla/seed1/report.json" source.family)" = '"UNIVLA"' ] || fail "the univla report is not UniVLA's"
  grep -q "against univla: Modularity" "$STUDY_OUT/tables.md" || fail "no ordering against the baseline: $(cat "$STUDY_OUT/tables.md")"
  grep -q "Not run yet: n1, n1-wide" "$STUDY_OUT/tables.md" || fail "tables.md does not list the variants not run"
  # Resumable: a second call skips the finished runs; the tables come from the reports alone.
  bash "$src/scripts/study.sh" --only n4,univla,dreamdojo,moto,lapa > study2.log 2>&1 || fail "study.sh again: $(cat study2.log)"
  [ "$(grep -c 'done, skipped' study2.log)" = 5 ] || fail "finished runs were not skipped: $(cat study2.log)"
  # A data set is kept with its synth arguments: one made with others is made again, one given is kept.
  [ -f "$STUDY_RUNS/data/ceiling.args" ] && [ ! -e "$STUDY_RUNS/data/train.args" ] ||
    fail "the sets' arguments: $(ls "$STUDY_RUNS/data")"
  train_sum=$(cat "$STUDY_RUNS"/data/train/* | cksum)
  rm -rf "$STUDY_OUT/supervised-ceiling"
  STUDY_CEILING_SYNTH_SET="$STUDY_CEILING_SYNTH_SET --set synth.seed=5" bash "$src/scripts/study.sh" --only supervised-ceiling \
    > study-ceiling.log 2>&1 || fail "study.sh with the ceiling's data changed: $(cat study-ceiling.log)"
  grep -q "synth.seed=5" "$STUDY_RUNS/data/ceiling.args" || fail "the ceiling's set was not made again: $(cat "$STUDY_RUNS/data/ceiling.args")"
  [ "$(cat "$STUDY_RUNS"/data/train/* | cksum)" = "$train_sum" ] || fail "the given training set was made again"
  "$check" has "$STUDY_OUT/supervised-ceiling/seed1/report.json" nmse
  [ -s "$STUDY_RUNS/ceiling-seed1.pt" ] || fail "the study kept no network of its ceiling: $(ls "$STUDY_RUNS")"
  # One run's learning over its kept checkpoints (steps 3 and 6): a report each, a table, a picture.
  bash "$src/scripts/study.sh" --over-training n4 > study-over.log 2>&1 || fail "study.sh --over-training: $(cat study-over.log)"
  for c in 3 6; do
    r=$STUDY_OUT/n4/seed1/over_training/step-00000000$c
    "$check" stat "$r/report.json" information.probe_nmse_id causal.noise.diag causal.noise.leakage
    [ "$("$check" get "$r/report.json" source.step)" = $c ] || fail "$r evaluated another step"
    [ ! -e "$r/gates.png" ] || fail "the pictures of $r were kept"
    grep -q "^| $c | [0-9]" "$STUDY_OUT/tables.md" || fail "no row for step $c: $(cat "$STUDY_OUT/tables.md")"
  done
  grep -q "^### Over training: n4 seed1" "$STUDY_OUT/tables.md" || fail "no over-training table"
  png "$STUDY_OUT/n4/seed1/over_training.png"
  bash "$src/scripts/study.sh" --over-training n4 > study-over2.log 2>&1 || fail "study.sh --over-training again"
  [ "$(grep -c 'done, skipped' study-over2.log)" = 2 ] || fail "evaluated checkpoints were not skipped: $(cat study-over2.log)"
  cp "$STUDY_OUT/tables.md" tables-1.md
  rm -rf "$STUDY_RUNS"
  bash "$src/scripts/study.sh" --tables-only > study3.log 2>&1 || fail "study.sh --tables-only: $(cat study3.log)"
  diff <(tail -n +2 tables-1.md) <(tail -n +2 "$STUDY_OUT/tables.md") || fail "the tables changed without the runs"
  ;;
sources)  # --data given twice (issue 12): a report per store at its training source's stride, side by side
  synth data
  synth data2 --set synth.seed=7
  printf 'base: "%s"\ndata {\n  sources { path: "%s" weight: 2 }\n  sources { path: "%s" weight: 1 stride: 3 }\n}\n' \
    "$smoke" "$work/data" "$work/data2" > mix.pbtxt
  mpirun "${flags[@]}" -np 2 "$gdlam" train --config mix.pbtxt --set train.steps=3 --set train.checkpoint_every=3 \
    --run-dir run --log-level warn
  ev log --checkpoint run --data data --data data2 --out ev
  for k in 0_data 1_data2; do [ -s ev/$k/report.json ] && [ -s ev/$k/report.md ] || fail "no report in ev/$k"; done
  grep -qF "| stride | 2 | 3 |" ev/sources.md || fail "sources.md lacks the strides 2 and 3: $(head -8 ev/sources.md)"
  grep -q "^| causal\.cross_r2" ev/sources.md || fail "sources.md lacks causal.cross_r2"
  [ "$("$check" get ev/sources.json 1_data2.stride)" = 3 ] || fail "source 1 evaluated at stride $("$check" get ev/sources.json 1_data2.stride)"
  [ "$("$check" get ev/1_data2/report.json sets.causal)" = 16 ] || fail "source 1's report has no causal set"
  ;;
flip)  # a run whose newest checkpoint is damaged: eval and encode use the previous one, with a warning
  prepare
  flip run/step-000000006/model.h5
  ev log --checkpoint run --data data --out ev
  grep -q "step-000000006: model.h5 fails its CRC-32C" log || fail "the damage was not reported: $(cat log)"
  [ "$("$check" get ev/report.json source.step)" = 3 ] || fail "evaluated step $("$check" get ev/report.json source.step)"
  png ev/{response_matrix,gates}.png
  "$gdlam" encode --checkpoint run --data data --out enc.h5 --log-level warn > log 2>&1 || fail "$(cat log)"
  [ "$("$check" attr enc.h5 checkpoint_step)" = 3 ] || fail "exported step $("$check" attr enc.h5 checkpoint_step)"
  reject "latest names the damaged checkpoint" "step-000000006.*model.h5" ev-latest "$gdlam" eval --checkpoint run/latest \
    --data data --out ev-latest --log-level warn
  ;;
*) fail "unknown case $case" ;;
esac
echo "PASS: $case"
