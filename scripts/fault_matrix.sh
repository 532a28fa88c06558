#!/usr/bin/env bash
# The fault matrix (DESIGN "Hosts, restarts and faults"): each fault against a smoke run of 3
# workers on 2 hosts (Linux network namespaces, tests/hosts/hosts.sh: the coordinator and worker
# 0 on host 1, workers 1 and 2 on host 2) under the supervisor (scripts/launch.sh
# --max-restarts), and the same run without faults. One row per fault: the seconds from the
# fault to the supervisor's restart, what the log named, restarts, steps computed twice, and
# whether the final checkpoint's bytes equal the run without faults.
#   scripts/fault_matrix.sh [--rows ROW,ROW,...] [--out FILE] [--work DIR] [--gdlam BINARY] [--steps N]
# Rows: kill-worker kill-coordinator host-lost link-cut slow-link disk-full preempt (default: all).
# --out: the markdown table (default: docs/reliability.md with every row, else stdout only).
# Needs root (namespaces, tc, a tmpfs) and build/bin/gdlam. Exit 1 when a row's tensors differ.
set -euo pipefail
src=$(cd "$(dirname "$0")/.." && pwd)
rows=kill-worker,kill-coordinator,host-lost,link-cut,slow-link,disk-full,preempt
out="" work=/tmp/gdlam-fault-matrix gdlam=$src/build/bin/gdlam steps=24
while [ $# -gt 0 ]; do
  case $1 in
    --rows) rows=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --work) work=$2; shift 2 ;;
    --gdlam) gdlam=$2; shift 2 ;;
    --steps) steps=$2; shift 2 ;;
    *) echo "fault_matrix: unknown argument $1" >&2; exit 1 ;;
  esac
done
[ -n "$out" ] || [ "$rows" != kill-worker,kill-coordinator,host-lost,link-cut,slow-link,disk-full,preempt ] ||
  out=$src/docs/reliability.md
[ -x "$gdlam" ] || { echo "fault_matrix: build first (no $gdlam)" >&2; exit 1; }
rm -rf "$work" && mkdir -p "$work" && cd "$work"
fail() { echo "fault_matrix: FAILED: $*" >&2; exit 1; }
source "$src/tests/hosts/hosts.sh"
mounted=()
cleanup() {
  for m in "${mounted[@]}"; do umount "$m" 2> /dev/null || true; done
  hosts_down
}
hosts_up 2
trap cleanup EXIT

every=4 at=10  # the fault comes after step 10; the checkpoint before it is step 8
[ "$steps" -ge 14 ] || fail "--steps $steps: at least 14 (the faults come after step $at)"
export OMP_WAIT_POLICY=PASSIVE LAUNCH_GDLAM=$gdlam LAUNCH_BACKOFF_S=2 WORKERS=3
export LAUNCH_MPIRUN_FLAGS="${hosts_mpirun[*]} --map-by ppr:2:node"
"$gdlam" synth --config "$src/configs/smoke.pbtxt" --out data --log-level warn > /dev/null
train=(--config "$src/configs/smoke.pbtxt" --set data.path="$work/data" --set train.steps=$steps
       --set train.batch_size=6 --set train.checkpoint_every=$every --set train.intra_op_threads=1 --set train.watchdog_timeout_s=15
       --set train.keep_last=3)
lines() { [ -f "$1/metrics.jsonl" ] && wc -l < "$1/metrics.jsonl" || echo 0; }
final=$(printf 'step-%09d' $steps)

echo "fault_matrix: the run without faults ($steps steps on 2 hosts)"
t0=$SECONDS
"$src/scripts/launch.sh" --max-restarts 0 "${train[@]}" --run-dir "$work/ref" --log-level warn > ref.log 2>&1 ||
  fail "the run without faults: $(tail -n 5 ref.log)"
ref_s=$((SECONDS - t0))

# Starts a supervised run in DIR in the background ($job), and waits for step $at.
start() {
  local dir=$1
  "$src/scripts/launch.sh" --max-restarts 3 "${train[@]}" --run-dir "$work/$dir" --log-level info > "$dir.log" 2>&1 &
  job=$!
  for _ in $(seq 1200); do [ "$(lines "$dir")" -ge $at ] && return 0; sleep 0.1; done
  fail "$dir: the run did not reach step $at: $(tail -n 5 "$dir.log")"
}
now() { date +%s.%N; }
table=()
# Records DIR's row: fault time T, note.
row() {
  local name=$1 dir=$2 t=$3 note=$4 restarts=0 detect="-" cause="-" twice equal
  [ -f "$dir/restarts.jsonl" ] && restarts=$(wc -l < "$dir/restarts.jsonl")
  if [ "$restarts" -gt 0 ]; then
    detect=$(python3 -c 'import json, sys; r = json.loads(open(sys.argv[1]).readline()); print("%.1f" % (r["time"] - float(sys.argv[2])))' \
      "$dir/restarts.jsonl" "$t")
    cause=$(python3 -c 'import json, sys; print(json.loads(open(sys.argv[1]).readline())["cause"][:160])' "$dir/restarts.jsonl")
  fi
  twice=$(python3 -c 'import json, sys, collections
c = collections.Counter(json.loads(l)["step"] for l in open(sys.argv[1]))
print(sum(1 for n in c.values() if n > 1))' "$dir/metrics.jsonl")
  equal=yes
  for f in model.h5 optimizer.h5; do cmp -s "ref/$final/$f" "$dir/$final/$f" || equal=NO; done
  echo "fault_matrix: $name: restarts $restarts, detected after $detect s, steps twice $twice, equal $equal; $cause"
  table+=("| $name | $detect | ${cause//|/\\|} | $restarts | $twice | $equal | $note |")
  [ "$equal" = yes ] || bad=1
  last_restarts=$restarts
}
# A fault that ends a rank must have made the supervisor restart: equal tensors alone would also
# come from a fault that never landed.
restarted() { [ "$last_restarts" -ge 1 ] || { echo "fault_matrix: the fault did not land (no restart)" >&2; bad=1; }; }
bad=0 last_restarts=0

for r in ${rows//,/ }; do
  echo "fault_matrix: $r"
  case $r in
    kill-worker)
      start kw; t=$(now); kill -9 "$(cat kw/rank-2.pid)"
      wait $job || true; row "SIGKILL of worker 1 (host 2)" kw "$t" ""; restarted ;;
    kill-coordinator)
      start kc; t=$(now); kill -9 "$(cat kc/rank-0.pid)"
      wait $job || true; row "SIGKILL of the coordinator (host 1)" kc "$t" ""; restarted ;;
    host-lost)
      start hl; t=$(now); hosts_kill 2
      wait $job || true; row "host 2 lost (every process in it killed)" hl "$t" "the restart finds the host again"; restarted ;;
    link-cut)
      start lc; t=$(now); ip link set "${hosts_prefix}v2" down
      ( sleep 30; ip link set "${hosts_prefix}v2" up ) &
      wait $job || true; row "host 2's link down for 30 s" lc "$t" "the watchdog names the silence after 15 s; mpirun ends the job once the link is back" ;;
    slow-link)
      start sl; t=$(now); tc qdisc add dev "${hosts_prefix}v2" root tbf rate 50mbit burst 256kb latency 50ms
      wait $job || true
      tc qdisc del dev "${hosts_prefix}v2" root 2> /dev/null || true
      slow=$(python3 -c 'import json, sys
s = [json.loads(l) for l in open(sys.argv[1])]
a = [x["time/step_s"] for x in s if "time/step_s" in x]
print(f"{sum(a[:8]) / 8:.2f} s a step before, {sum(a[-8:]) / 8:.2f} s after" if len(a) >= 16 else "")' sl/metrics.jsonl 2> /dev/null || true)
      row "host 2's link at 50 Mbit/s (tc tbf)" sl "$t" "goes on slower ($slow); the slow link is not named" ;;
    disk-full)
      mkdir -p df && mount -t tmpfs -o size=64m tmpfs df && mounted+=("$work/df")
      start df
      size=$(du -sk "df/step-000000008" | cut -f1)
      avail=$(df -k --output=avail "$work/df" | tail -n 1)
      t=$(now); head -c $(( (avail - size / 2) * 1024 )) /dev/zero > df/filler 2> /dev/null || true
      for _ in $(seq 600); do [ -f df/restarts.jsonl ] && break; sleep 0.1; done
      rm -f df/filler  # space again before the restart
      wait $job || true; row "disk full at a checkpoint write (64 MB tmpfs)" df "$t" "the checkpoint before it stays valid" ;;
    preempt)
      # Every process of the job at once, as a scheduler's preemption does: the supervisor,
      # mpirun, Open MPI's daemons and the ranks on both hosts.
      start pe; t=$(now)
      victims=("$job" $(pgrep -f "mpirun .*$work/pe" || true) $(ip netns pids "${hosts_prefix}h1") $(ip netns pids "${hosts_prefix}h2"))
      kill -TERM "${victims[@]}" 2> /dev/null || true
      wait $job && prc=0 || prc=$?
      stopped=$(grep -o "stopped after step [0-9]* with a checkpoint" pe.log | tail -n 1 || true)
      "$src/scripts/launch.sh" --max-restarts 0 "${train[@]}" --run-dir "$work/pe" --resume auto --log-level info >> pe.log 2>&1 ||
        fail "preempt: the new launch: $(tail -n 5 pe.log)"
      from=$(grep -o "resuming from [^ ]* (step [0-9]*)" pe.log | tail -n 1 | grep -o "step [0-9]*)" | tr -d ')' || true)
      row "SIGTERM to every process of the job (preemption), then a new launch" pe "$t" \
        "${#victims[@]} processes; the supervisor exited $prc${stopped:+, the coordinator $stopped}; the new launch resumed from ${from:-?}" ;;
    *) fail "unknown row $r" ;;
  esac
done

report() {
  echo "| fault | detected (s) | what the log names | restarts | steps computed twice | final tensors equal | note |"
  echo "|---|---|---|---|---|---|---|"
  printf '%s\n' "${table[@]}"
}
if [ -n "$out" ]; then
  {
    echo "# Reliability: the fault matrix"
    echo
    echo "Written by \`scripts/fault_matrix.sh\` on $(date -u +%Y-%m-%d) ($(nproc) cores): the smoke config, $steps steps, a checkpoint every"
    echo "$every, 3 workers on 2 hosts (network namespaces on one machine, TCP between them), each fault after"
    echo "step $at under \`scripts/launch.sh --max-restarts 3\`, against the same run without faults ($ref_s s)."
    echo "\"Detected\": seconds from the fault to the supervisor's restart record (the job ended and"
    echo "its cause was read). \"Steps computed twice\": steps after the checkpoint resumed from."
    echo
    echo "Command: \`scripts/fault_matrix.sh\` (as root, after \`scripts/build.sh\`; $((SECONDS / 60)) minutes here). CI runs"
    echo "three of the rows (\`ctest -R fault_matrix\`)."
    echo
    report
  } > "$out"
  echo "fault_matrix: wrote $out"
fi
report
exit $bad
