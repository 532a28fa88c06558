#!/usr/bin/env bash
# MPI integration tests of `gdlam train` (issue 4), one case per CTest test:
#   train_tests.sh CASE GDLAM TRAIN_CHECK SOURCE_DIR WORK_DIR
set -euo pipefail
self=$(readlink -f "$0")
case=$1 gdlam=$2 check=$3 src=$4 work=$5
source "$(dirname "$self")/mpi_case.sh"
[ -n "${GDLAM_TEST_STALL:-}" ] && flags+=(-x GDLAM_TEST_STALL)
[ -n "${GDLAM_TEST_NAN:-}" ] && flags+=(-x GDLAM_TEST_NAN)
[ -n "${GDLAM_TEST_OOM:-}" ] && flags+=(-x GDLAM_TEST_OOM)
mpi() { local np=$1; shift; mpirun "${flags[@]}" -np "$np" "$gdlam" train "$@"; }
"$gdlam" synth --config "$src/configs/smoke.pbtxt" --out data --log-level warn >/dev/null
cfgargs=(--config "$src/configs/smoke.pbtxt" --set data.path="$work/data")
base=("${cfgargs[@]}" --log-level warn)
lines() { [ -f "$1/metrics.jsonl" ] && wc -l < "$1/metrics.jsonl" || echo 0; }

case $case in
equivalence)  # W=2 x b = W=1 x 2b = W=1 x (2 micro-batches of b), after 5 steps
  s=(--set train.steps=5 --set train.batch_size=4 --set train.checkpoint_every=5)
  mpi 3 "${base[@]}" "${s[@]}" --run-dir w2
  mpi 2 "${base[@]}" "${s[@]}" --run-dir w1
  mpi 2 "${base[@]}" "${s[@]}" --set train.grad_accum=2 --run-dir acc
  "$check" compare w2/step-000000005 w1/step-000000005 1e-5
  "$check" compare acc/step-000000005 w1/step-000000005 1e-5
  ;;
family)  # a baseline family (UniVLA: VQ, code restart every 2 steps): W=2 = W=1; a resumed run byte-identical
  u=(--set model.family=UNIVLA --set model.univla.width=32 --set model.univla.encoder_depth=1
     --set model.univla.decoder_depth=1 --set model.univla.num_heads=2 --set model.univla.vq.restart_every=2)
  s=(--set train.steps=6 --set train.batch_size=4 --set train.checkpoint_every=3)
  mpi 3 "${cfgargs[@]}" "${u[@]}" "${s[@]}" --run-dir w2 --log-level info > w2.log 2>&1 || fail "UniVLA training: $(cat w2.log)"
  grep -q "codes unused in the batch restarted" w2.log || fail "no code was restarted in 6 steps: $(cat w2.log)"
  grep -q '"loss/feature_mse"' w2/metrics.jsonl || fail "metrics.jsonl lacks UniVLA's loss terms: $(head -2 w2/metrics.jsonl)"
  mpi 2 "${cfgargs[@]}" "${u[@]}" "${s[@]}" --run-dir w1 --log-level info > w1.log 2>&1 || fail "UniVLA on 1 worker: $(cat w1.log)"
  # Every worker restarts the same codes, and 2 workers the ones 1 worker does: usage is summed.
  restarts() { grep -o "step [0-9]*: [0-9]* of [0-9]* codes unused in the batch restarted" "$1" | sort -u; }
  [ "$(restarts w2.log | wc -l)" -eq 3 ] || fail "expected restarts at steps 2, 4, 6 (one line each, all workers alike): $(restarts w2.log)"
  diff <(restarts w2.log) <(restarts w1.log) || fail "1 and 2 workers restarted different codes"
  # Parameters within 1e-4, not GDLAM's 1e-5: the temporal attention's key weights get gradients
  # near float rounding at the start (softmax over two near-equal keys), which AdamW turns into
  # steps of up to lr = 3e-3 whatever their size; measured 3.1e-5 after 6 steps.
  "$check" compare w2/step-000000006 w1/step-000000006 1e-4
  mpi 3 "${base[@]}" "${u[@]}" "${s[@]}" --run-dir split --stop-at-step 3
  mpi 3 "${base[@]}" "${u[@]}" "${s[@]}" --run-dir split --resume auto
  for f in model.h5 optimizer.h5; do
    cmp w2/step-000000006/$f split/step-000000006/$f || fail "$f of the resumed UniVLA run differs byte for byte"
  done
  ;;
lapa)  # LAPA (NSVQ, dead codes replaced after step 10 from the uses counted since step 0):
        # W=2 = W=1, the same replacements; resumed at 8, the counts come back from model.h5
  u=(--set model.family=LAPA --set model.lapa.width=32 --set model.lapa.spatial_depth=1 --set model.lapa.temporal_depth=1
     --set model.lapa.decoder_depth=1 --set model.lapa.num_heads=2 --set model.lapa.patch_size=8)
  s=(--set train.steps=12 --set train.batch_size=4 --set train.checkpoint_every=4)
  mpi 3 "${cfgargs[@]}" "${u[@]}" "${s[@]}" --run-dir w2 --log-level info > w2.log 2>&1 || fail "LAPA training: $(cat w2.log)"
  replaced() { grep -o "step [0-9]*: [0-9]* of [0-9]* codes chosen in fewer than [0-9.]* steps replaced" "$1" | sort -u; }
  [ "$(replaced w2.log | wc -l)" -eq 1 ] || fail "expected one replacement, after step 11: $(replaced w2.log) $(cat w2.log)"
  grep -q '"loss/pixel_mse"' w2/metrics.jsonl || fail "metrics.jsonl lacks LAPA's loss: $(head -2 w2/metrics.jsonl)"
  mpi 2 "${cfgargs[@]}" "${u[@]}" "${s[@]}" --run-dir w1 --log-level info > w1.log 2>&1 || fail "LAPA on 1 worker: $(cat w1.log)"
  diff <(replaced w2.log) <(replaced w1.log) || fail "1 and 2 workers replaced different codes"
  "$check" compare w2/step-000000012 w1/step-000000012 1e-4
  mpi 3 "${cfgargs[@]}" "${u[@]}" "${s[@]}" --run-dir split --stop-at-step 8 --log-level warn
  mpi 3 "${cfgargs[@]}" "${u[@]}" "${s[@]}" --run-dir split --resume auto --log-level info > split.log 2>&1 ||
    fail "resumed LAPA run: $(cat split.log)"
  diff <(replaced w2.log) <(replaced split.log) || fail "the resumed run replaced other codes (lost counts?)"
  for f in model.h5 optimizer.h5; do
    cmp w2/step-000000012/$f split/step-000000012/$f || fail "$f of the resumed LAPA run differs byte for byte"
  done
  ;;
smoke)  # 1 + 2 ranks, 40 steps: the loss falls; metrics.jsonl and TensorBoard events parse
  mpi 3 "${base[@]}" --run-dir run
  "$check" metrics run 40
  "$check" events run 40
  "$check" verify run
  ;;
resume)  # 30 steps straight vs 15, stop, resume, 15: byte-identical parameters and moments
  s=(--set train.steps=30 --set train.checkpoint_every=15)
  mpi 3 "${base[@]}" "${s[@]}" --run-dir straight
  mpi 3 "${base[@]}" "${s[@]}" --run-dir split --stop-at-step 15
  [ -d split/step-000000015 ] && [ ! -d split/step-000000030 ] || fail "--stop-at-step 15 did not stop at 15"
  mpi 3 "${base[@]}" "${s[@]}" --run-dir split --resume auto
  "$check" compare straight/step-000000030 split/step-000000030 0
  # Equal state, equal bytes: no HDF5 timestamps in the tensor files (DESIGN 7).
  for f in model.h5 optimizer.h5; do
    cmp straight/step-000000030/$f split/step-000000030/$f || fail "$f of the resumed run differs byte for byte"
  done
  # Another worker count re-shards from the same stream position.
  mpi 2 "${base[@]}" --set train.steps=40 --set train.checkpoint_every=15 --run-dir split --resume auto --force
  [ -d split/step-000000040 ] || fail "resume on 1 worker did not reach step 40"
  ;;
cache)  # issue 11: training from gdlam precompute's cache = training from pixels; foreign cache refused
  "$gdlam" precompute "${cfgargs[@]}" --out cache --float32 --log-level warn > precompute.log
  grep -q "written" precompute.log || fail "precompute printed no summary: $(cat precompute.log)"
  # Two ranks split the episode files and write the same shards as one process.
  mpirun "${flags[@]}" -np 2 "$gdlam" precompute "${cfgargs[@]}" --out cache2 --float32 --log-level warn > /dev/null
  for f in cache/*.tokens.h5; do cmp "$f" "cache2/$(basename "$f")" || fail "$f differs when made by 2 ranks"; done
  "$gdlam" precompute "${cfgargs[@]}" --out cache --float32 --log-level warn | grep -q "0 written" ||
    fail "a rerun of a finished precompute wrote shards again"
  s=(--set train.steps=5 --set train.checkpoint_every=5)
  mpi 2 "${base[@]}" "${s[@]}" --run-dir pixels
  mpi 2 "${base[@]}" "${s[@]}" --set data.feature_cache="$work/cache" --run-dir cached
  # The same tokens up to float32 rounding (another batching): the same training within 1e-4.
  "$check" compare cached/step-000000005 pixels/step-000000005 1e-4
  set +e
  mpi 2 "${base[@]}" "${s[@]}" --set data.feature_cache="$work/cache" --set train.seed=7 --run-dir foreign > foreign.log 2>&1
  rc=$?
  set -e
  [ $rc -ne 0 ] || fail "training accepted a cache made with another tokenizer"
  grep -q "tokenizer_hash" foreign.log || fail "the refusal does not name the field: $(cat foreign.log)"
  ;;
sharding)  # issue 11: sharded AdamW (ZeRO-1) = replicated within float rounding (the grad-norm
  # sum's order; bit for bit on 2 without clipping), on 2 and on 3 workers (pieces that do not divide
  # evenly); one checkpoint layout, so a sharded run resumes on another W, sharded or replicated.
  s=(--set train.steps=6 --set train.checkpoint_every=3 --set train.intra_op_threads=1)
  on=(--set train.optimizer_sharding=true)
  mpi 3 "${base[@]}" "${s[@]}" --run-dir rep
  mpi 3 "${cfgargs[@]}" "${s[@]}" "${on[@]}" --run-dir shd > shd.log 2>&1
  grep -q "AdamW moments per worker (sharded over 2 workers)" shd.log || fail "no optimizer-state line: $(cat shd.log)"
  "$check" compare shd/step-000000006 rep/step-000000006 1e-6
  "$check" compare shd/step-000000003 rep/step-000000003 1e-6
  mpi 4 "${base[@]}" "${s[@]}" --set train.batch_size=6 --run-dir rep3
  mpi 4 "${base[@]}" "${s[@]}" --set train.batch_size=6 "${on[@]}" --run-dir shd3
  "$check" compare shd3/step-000000006 rep3/step-000000006 1e-6
  # Without clipping, on 2 workers, nothing depends on an order of summation (the grad-norm sum
  # is not used; a + b = b + a in both collectives): bit for bit. On 3 workers MPI's reduce-scatter
  # and allreduce may add the three in other orders, so there it is float rounding only.
  u=(--set train.steps=3 --set train.checkpoint_every=3 --set train.intra_op_threads=1 --set train.grad_clip=0)
  mpi 3 "${base[@]}" "${u[@]}" --run-dir exact_rep
  mpi 3 "${base[@]}" "${u[@]}" "${on[@]}" --run-dir exact_shd
  "$check" compare exact_shd/step-000000003 exact_rep/step-000000003 0
  mpi 3 "${base[@]}" "${s[@]}" "${on[@]}" --run-dir split --stop-at-step 3
  cp -r split split1
  mpi 2 "${base[@]}" "${s[@]}" "${on[@]}" --run-dir split1 --resume auto --force  # sharded, 1 worker
  "$check" compare split1/step-000000006 rep/step-000000006 1e-5
  mpi 3 "${base[@]}" "${s[@]}" --run-dir split --resume auto --force  # replicated, 2 workers
  "$check" compare split/step-000000006 rep/step-000000006 1e-6
  ;;
nonfinite)  # NaN on one worker from step 3: skipped everywhere; 3 in a row (> 2) stop with a checkpoint
  set +e
  GDLAM_TEST_NAN=1:3 "$self" _nan "$gdlam" "$check" "$src" "$work/nan" > log 2>&1
  rc=$?
  set -e
  [ $rc -ne 0 ] || fail "exit 0 after too many non-finite steps: $(cat log)"
  grep -q "non-finite loss or gradient, skipped on every worker (3 in a row" log || fail "skips not logged: $(cat log)"
  grep -q "stopping with a checkpoint of the last good state" log || fail "no stop message: $(cat log)"
  [ "$(cat nan/run/latest)" = "step-000000006" ] || fail "latest is $(cat nan/run/latest), expected step-000000006"
  "$check" verify nan/run
  ;;
oom)  # out of memory in a step (LibTorch's error, injected): one line naming the batch, a non-zero exit, the checkpoint before intact
  set +e
  GDLAM_TEST_OOM=1:7 "$self" _oom "$gdlam" "$check" "$src" "$work/oom" > log 2>&1
  rc=$?
  set -e
  [ $rc -ne 0 ] || fail "exit 0 after an out-of-memory error: $(cat log)"
  grep -q "worker 1 failed at step 7: out of memory on cpu at step 7 with 2 pairs per worker in 1 micro-batch(es) of 2; lower train.batch_size" log ||
    fail "no one-line out-of-memory message: $(cat log)"
  if grep -q "Exception raised from\|frame #" log; then fail "a stack trace reached the log: $(cat log)"; fi
  [ "$(cat oom/run/latest)" = "step-000000005" ] || fail "latest is $(cat oom/run/latest), expected step-000000005"
  "$check" verify oom/run
  ;;
_oom)
  mpi 3 "${base[@]}" --set train.steps=20 --set train.batch_size=4 --set train.checkpoint_every=5 --run-dir run
  ;;
_nan)
  mpi 3 "${cfgargs[@]}" --set train.steps=20 --set train.max_nonfinite_in_row=2 --run-dir run
  ;;
crash)  # SIGKILL a worker mid-run: non-zero exit, no half-written checkpoint, exact continuation
  s=(--set train.steps=30 --set train.checkpoint_every=5)
  mpi 3 "${base[@]}" "${s[@]}" --run-dir straight
  at=$(( 8 + RANDOM % 12 ))
  ( mpi 3 "${base[@]}" "${s[@]}" --run-dir crash ) & job=$!
  while [ "$(lines crash)" -lt $at ] && kill -0 $job 2>/dev/null; do sleep 0.05; done
  kill -0 $job 2>/dev/null || fail "the job ended by itself before step $at: $(lines crash) steps"
  kill -9 "$(cat crash/rank-2.pid)"
  if wait $job; then fail "the job exited 0 after a worker was killed"; fi
  echo "killed worker 2 after $(lines crash) steps (target $at)"
  "$check" verify crash
  mpi 3 "${base[@]}" "${s[@]}" --run-dir crash --resume auto
  "$check" compare straight/step-000000030 crash/step-000000030 0
  ;;
flip)  # one flipped byte in the newest checkpoint: detected, the previous one is used
  s=(--set train.steps=10 --set train.checkpoint_every=5)
  mpi 3 "${base[@]}" "${s[@]}" --run-dir good
  mpi 3 "${base[@]}" "${s[@]}" --run-dir bad
  f=bad/step-000000010/model.h5
  off=$(( $(stat -c %s $f) / 2 ))
  printf "$(printf '\\x%02x' $(( ( $(od -An -tu1 -j $off -N1 $f) ^ 1 ) )))" | dd of=$f bs=1 seek=$off conv=notrunc status=none
  out=$(mpi 3 "${cfgargs[@]}" "${s[@]}" --run-dir bad --resume auto 2>&1)
  echo "$out" | grep -q "damaged checkpoint skipped: .*step-000000010.*model.h5" || fail "damage not reported: $out"
  echo "$out" | grep -q "resuming from bad/step-000000005" || fail "did not resume from the previous checkpoint: $out"
  "$check" compare good/step-000000010 bad/step-000000010 0
  ;;
sigterm)  # SIGTERM to the coordinator: a checkpoint within one step, exit 0
  ( mpi 3 "${base[@]}" --set train.steps=100000 --set train.checkpoint_every=100000 --run-dir run ) & job=$!
  while [ "$(lines run)" -lt 3 ]; do kill -0 $job 2>/dev/null || fail "run ended early"; sleep 0.05; done
  # The steps logged when the signal lands lie between the counts just before and just after
  # `kill` (a smoke step can be shorter than the shell takes to send it). The step in flight
  # finishes, the next one is planned with the checkpoint: at most 2 steps after the signal.
  n=$(lines run)
  kill -TERM "$(cat run/rank-0.pid)"
  n_after=$(lines run)
  wait $job || fail "exit code $? after SIGTERM, expected 0"
  step=$(sed 's/step-0*//' run/latest)
  echo "SIGTERM after $n-$n_after steps: checkpoint at step $step"
  [ "$step" -ge "$n" ] && [ "$step" -le $(( n_after + 2 )) ] || fail "checkpoint at $step, signal at $n-$n_after"
  "$check" verify run
  # As soon as the pid file is there (the workers still setting up): kept for the first step, not fatal.
  ( mpi 3 "${base[@]}" --set train.steps=100000 --set train.checkpoint_every=100000 --run-dir early ) & job=$!
  for _ in $(seq 2000); do [ -s early/rank-0.pid ] && break; sleep 0.01; done
  [ -s early/rank-0.pid ] || fail "no rank-0.pid after 20 s"
  kill -TERM "$(cat early/rank-0.pid)"
  n=$(lines early)
  wait $job || fail "exit code $? after a SIGTERM during the setup, expected 0"
  step=$(sed 's/step-0*//' early/latest)
  echo "SIGTERM after $n steps: checkpoint at step $step"
  [ "$step" -ge 1 ] && [ "$step" -le $(( n + 2 )) ] || fail "checkpoint at $step, signal after $n steps"
  "$check" verify early
  ;;
watchdog)  # a stalled worker is named and the job ends non-zero within the timeout
  start=$(date +%s)
  if GDLAM_TEST_STALL=1:3 "$self" _stalled "$gdlam" "$check" "$src" "$work/stall" > log 2>&1; then fail "exit 0: $(cat log)"; fi
  took=$(( $(date +%s) - start ))
  # Only the stalled worker, at the step it stalls (a healthy worker slowed by load is not named).
  grep -q "watchdog: worker 1 (rank 2) silent for [0-9]* s at step 3 " log || fail "stalled worker not named: $(cat log)"
  [ $took -lt 60 ] || fail "took $took s"
  echo "watchdog ended the job after $took s"
  ;;
_stalled)
  mpi 3 "${base[@]}" --set train.watchdog_timeout_s=10 --run-dir run
  ;;
badlaunch)  # each bad launch is one clear error
  out=$(mpirun "${flags[@]}" -np 1 "$gdlam" train "${base[@]}" --run-dir one 2>&1) && fail "1 rank accepted"
  echo "$out" | grep -q "needs 1 coordinator + at least 1 worker" || fail "$out"
  out=$(mpi 4 "${base[@]}" --run-dir three 2>&1) && fail "batch 8 on 3 workers accepted"
  echo "$out" | grep -q "train.batch_size = 8 does not divide by the 3 workers" || fail "$out"
  mpi 3 "${base[@]}" --set train.steps=2 --run-dir mine >/dev/null
  out=$(mpi 3 "${base[@]}" --set train.steps=3 --run-dir mine 2>&1) && fail "another config's run dir accepted"
  echo "$out" | grep -q "belongs to another config" || fail "$out"
  mpi 3 "${base[@]}" --set train.steps=3 --run-dir mine --force >/dev/null
  ;;
commitfail)  # a checkpoint that cannot be committed ends the whole job with the reason, no hang
  mkdir -p run/latest/blocker  # `latest` cannot be replaced by a file
  start=$(date +%s)
  if out=$(timeout 120 mpirun "${flags[@]}" -np 3 "$gdlam" train "${base[@]}" --set train.checkpoint_every=3 --run-dir run 2>&1); then
    fail "exit 0 with an uncommittable checkpoint"
  fi
  [ $(( $(date +%s) - start )) -lt 100 ] || fail "the job hung"
  echo "$out" | grep -q "gdlam: error: .*latest: cannot rename" || fail "reason not reported: $out"
  ;;
hosts)  # two hosts (network namespaces, TCP between them, tests/hosts/) = one host of the same W, bit for bit
  source "$src/tests/hosts/hosts.sh"
  hosts_up 2
  s=(--set train.steps=6 --set train.batch_size=6 --set train.checkpoint_every=3 --set train.intra_op_threads=1)
  mpi 4 "${base[@]}" "${s[@]}" --run-dir one
  # Two ranks per host, in order: the coordinator and worker 0 on the first, workers 1 and 2 on the second.
  mpirun "${flags[@]}" "${hosts_mpirun[@]}" -np 4 --map-by ppr:2:node "$gdlam" train "${cfgargs[@]}" "${s[@]}" \
    --run-dir two --log-level info > two.log 2>&1 || fail "the 2-host run failed: $(tail -n 5 two.log)"
  grep -q "workers: 3 on 2 host(s), 1 on worker 0's" two.log || fail "the workers do not see 2 hosts: $(grep workers: two.log)"
  [ "$(cut -d' ' -f2 hosts.log | sort -u | wc -l)" -eq 2 ] || fail "Open MPI entered $(sort -u hosts.log | wc -l) host(s), not 2"
  for f in model.h5 optimizer.h5; do
    cmp one/step-000000006/$f two/step-000000006/$f || fail "$f of the 2-host run differs from the 1-host run's"
  done
  echo "2 hosts = 1 host after 6 steps, byte for byte ($(sort -u hosts.log | tr '\n' ' '))"
  ;;
supervisor)  # scripts/launch.sh --max-restarts: a worker SIGKILLed mid-run is restarted from the last checkpoint
            # and ends with the uninterrupted run's bytes; a fault that repeats stops after N restarts, naming it
  s=(--set train.steps=16 --set train.checkpoint_every=4 --set train.intra_op_threads=1)
  mpi 3 "${base[@]}" "${s[@]}" --run-dir straight
  export LAUNCH_GDLAM=$gdlam LAUNCH_BACKOFF_S=1
  WORKERS=2 "$src/scripts/launch.sh" --max-restarts 2 "${base[@]}" "${s[@]}" --run-dir "$work/sup" > sup.log 2>&1 &
  sup=$!
  for _ in $(seq 600); do [ "$(lines sup)" -ge 6 ] && break; sleep 0.1; done
  [ "$(lines sup)" -ge 6 ] || fail "the supervised run did not reach step 6: $(tail -n 5 sup.log)"
  kill -9 "$(cat sup/rank-2.pid)"
  wait $sup || fail "the supervised run failed: $(tail -n 5 sup.log)"
  [ "$(wc -l < sup/restarts.jsonl)" -eq 1 ] || fail "expected one restart: $(cat sup/restarts.jsonl)"
  grep -q '"cause": ".*rank 2.*signal 9' sup/restarts.jsonl || fail "the restart's cause does not name rank 2 and SIGKILL: $(cat sup/restarts.jsonl)"
  grep -q "restart 1 of 2 in 1 s" sup.log || fail "no restart line: $(grep launch: sup.log)"
  grep -qE "restart 1 of this job \(scripts/launch.sh\), from step (4|8|12);" sup.log ||
    fail "the restart did not resume from the checkpoint before the kill: $(grep -i restart sup.log)"
  tail -n 1 sup/metrics.jsonl | grep -q '"restarts": 1' || fail "metrics.jsonl does not count the restart: $(tail -n 1 sup/metrics.jsonl)"
  for f in model.h5 optimizer.h5; do
    cmp straight/step-000000016/$f sup/step-000000016/$f || fail "$f after the restart differs from the uninterrupted run's"
  done
  # Out of memory at step 6 on every attempt: one restart, then it stops with that cause and a non-zero exit.
  set +e
  GDLAM_TEST_OOM=1:6 WORKERS=2 "$src/scripts/launch.sh" --max-restarts 1 "${base[@]}" "${s[@]}" --run-dir "$work/oom" > oom.log 2>&1
  rc=$?
  set -e
  [ $rc -ne 0 ] || fail "a fault on every attempt ended with exit 0"
  grep -q "stopping after 1 restart(s) (--max-restarts 1); last cause (exit [0-9]*): .*out of memory" oom.log ||
    fail "the supervisor does not stop with the cause: $(grep launch: oom.log)"
  [ "$(wc -l < oom/restarts.jsonl)" -eq 1 ] || fail "expected one restart: $(cat oom/restarts.jsonl)"
  # TERM while the supervisor waits to restart: it stops there (exit 0), no restart after the wait.
  GDLAM_TEST_OOM=1:6 LAUNCH_BACKOFF_S=60 WORKERS=2 "$src/scripts/launch.sh" --max-restarts 2 "${base[@]}" "${s[@]}" \
    --run-dir "$work/backoff" > backoff.log 2>&1 &
  sup=$!
  for _ in $(seq 600); do grep -q "restart 1 of 2 in 60 s" backoff.log && break; sleep 0.1; done
  grep -q "restart 1 of 2 in 60 s" backoff.log || fail "no back-off: $(tail -n 3 backoff.log)"
  t0=$SECONDS
  kill -TERM $sup
  wait $sup || fail "TERM during the back-off: exit $?: $(tail -n 3 backoff.log)"
  [ $((SECONDS - t0)) -lt 30 ] || fail "TERM during the back-off waited it out ($((SECONDS - t0)) s)"
  grep -q "stopped by a signal during the back-off: not restarting" backoff.log && [ "$(wc -l < backoff/restarts.jsonl)" -eq 1 ] ||
    fail "TERM during the back-off: $(grep launch: backoff.log)"
  # Too many non-finite steps in a row (exit 3): the same state would diverge again, no restart.
  set +e
  GDLAM_TEST_NAN=1:3 WORKERS=2 "$src/scripts/launch.sh" --max-restarts 2 "${base[@]}" "${s[@]}" --run-dir "$work/nan" > nan.log 2>&1
  rc=$?
  set -e
  [ $rc -eq 3 ] || fail "non-finite steps: exit $rc, expected 3: $(tail -n 3 nan.log)"
  grep -q "launch: exit 3 .*not restarting" nan.log && [ ! -e nan/restarts.jsonl ] || fail "exit 3 was restarted: $(grep launch: nan.log)"
  # TERM to the supervisor: the coordinator checkpoints and stops, no restart; a new launch finishes the run.
  WORKERS=2 "$src/scripts/launch.sh" --max-restarts 2 "${base[@]}" "${s[@]}" --run-dir "$work/term" > term.log 2>&1 &
  sup=$!
  for _ in $(seq 600); do [ "$(lines term)" -ge 6 ] && break; sleep 0.1; done
  [ "$(lines term)" -ge 6 ] || fail "the supervised run did not reach step 6: $(tail -n 5 term.log)"
  kill -TERM $sup
  wait $sup || fail "TERM to the supervisor: a non-zero exit: $(tail -n 3 term.log)"
  grep -q "launch: the job stopped after step [0-9]* with a checkpoint (not the end of training): not restarting" term.log ||
    fail "TERM: no stop line: $(grep -E 'launch:|stopped' term.log)"
  [ ! -e term/restarts.jsonl ] || fail "TERM was restarted: $(cat term/restarts.jsonl)"
  WORKERS=2 "$src/scripts/launch.sh" --max-restarts 2 "${base[@]}" "${s[@]}" --run-dir "$work/term" --resume=auto >> term.log 2>&1 ||
    fail "the launch after the stop: $(tail -n 3 term.log)"
  for f in model.h5 optimizer.h5; do
    cmp straight/step-000000016/$f term/step-000000016/$f || fail "$f after the stop and the new launch differs"
  done
  echo "supervisor: $(cat sup/restarts.jsonl)"
  ;;
slurm)  # scripts/slurm/train.sbatch on a one-node Slurm cluster (tests/slurm/): scancel --signal=TERM --batch makes
       # the job checkpoint and requeue itself; the requeued job resumes and ends with the uninterrupted run's bytes
  source "$src/tests/slurm/slurm.sh"
  slurm_up
  s=(--set train.steps=16 --set train.checkpoint_every=4 --set train.intra_op_threads=1)
  mpi 3 "${base[@]}" "${s[@]}" --run-dir straight
  export LAUNCH_GDLAM=$gdlam LAUNCH_BACKOFF_S=1 GDLAM_ROOT=$src
  job=$(sbatch --parsable -N 1 -n 3 --overcommit -o "$work/job.out" "$src/scripts/slurm/train.sbatch" "${base[@]}" "${s[@]}" \
        --run-dir "$work/sl")
  for _ in $(seq 1200); do [ "$(lines sl)" -ge 6 ] && break; sleep 0.1; done
  [ "$(lines sl)" -ge 6 ] || fail "the Slurm job did not reach step 6 (state $(slurm_state "$job")): $(tail -n 5 job.out 2>&1)"
  scancel --signal=TERM --batch "$job"
  # Slurm holds a requeued job for its credentials' lifetime (two minutes): start it a few seconds
  # from now instead. Not at once: slurmd refuses a credential issued in the second the previous
  # run's was revoked ("Job credential revoked", the job FAILED), found under load.
  for _ in $(seq 600); do [ "$(slurm_state "$job")" = PENDING ] && break; sleep 0.1; done
  [ "$(slurm_state "$job")" = PENDING ] || fail "the stopped job is $(slurm_state "$job"), not PENDING: $(tail -n 5 job.out)"
  scontrol update JobId="$job" StartTime=now+3 || fail "scontrol could not move the requeued job's start"
  for _ in $(seq 3000); do
    case "$(slurm_state "$job")" in COMPLETED|FAILED|CANCELLED|TIMEOUT|NODE_FAIL|BOOT_FAIL|OUT_OF_MEMORY) break ;; esac
    sleep 0.1
  done
  [ "$(slurm_state "$job")" = COMPLETED ] ||
    fail "job $job is $(slurm_state "$job"), not COMPLETED: $(tail -n 8 job.out)
slurmctld: $(grep -E "JobId=$job\b" slurm/log/slurmctld.log | tail -n 8)"
  grep -q "requeueing job $job" job.out || fail "the stopped job did not requeue itself: $(grep -E 'train.sbatch|launch:' job.out)"
  grep -q "job $job (restart count 1)" job.out || fail "the job did not run again after the requeue: $(grep train.sbatch job.out)"
  for f in model.h5 optimizer.h5; do
    cmp straight/step-000000016/$f sl/step-000000016/$f || fail "$f after the requeue differs from the uninterrupted run's"
  done
  echo "slurm: $(grep -E 'train.sbatch|launch: the job' job.out | tr '\n' ';')"
  ;;
mixture)  # a 3:1 mixture of two worlds (issue 12), the second 0.3 s ahead: inspect shows it; 20 steps straight
          # vs 10, stop, resume, 10: byte-identical parameters and moments
  "$gdlam" synth --config "$src/configs/smoke.pbtxt" --set synth.seed=5 --set synth.num_episodes=6 --out data2 \
    --log-level warn >/dev/null
  printf 'base: "%s"\ndata {\n  sources { path: "%s" weight: 3 }\n  sources { path: "%s" weight: 1 stride_seconds: 0.3 }\n}\n' \
    "$src/configs/smoke.pbtxt" "$work/data" "$work/data2" > mix.pbtxt
  "$gdlam" inspect --config mix.pbtxt | tee inspect.txt
  grep -q "75.0%" inspect.txt && grep -q "3 (0.30 s)" inspect.txt || fail "inspect does not show the mixture's shares and strides"
  m=(--config mix.pbtxt --set train.steps=20 --set train.checkpoint_every=10)
  mpi 3 "${m[@]}" --run-dir straight 2>&1 | tee straight.log
  grep -q "data source 1: $work/data2 (25.0% of pairs, stride 3" straight.log || fail "the workers did not read both sources"
  mpi 3 "${m[@]}" --log-level warn --run-dir split --stop-at-step 10
  mpi 3 "${m[@]}" --log-level warn --run-dir split --resume auto
  "$check" compare straight/step-000000020 split/step-000000020 0
  ;;
*) fail "unknown case $case" ;;
esac
echo "PASS: $case"
