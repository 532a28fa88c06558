#!/usr/bin/env bash
# The CUDA check, on a GPU machine (run from the repository root, as root): unpacks the dependency
# bundle that scripts/gpu_bundle.sh made (gpu-bundle/), builds gdlam with the CUDA code path against
# the machine's own LibTorch, runs the CUDA tests (tests/test_cuda.cpp: the CPU's numbers, bf16
# against fp32 over 200 steps, a deterministic resume bit for bit, the out-of-memory line) and the
# attention tests, then measures the paper's step in bf16 (`bench step`, batch 1 and the largest of
# GDLAM_GPU_CHECK_BENCH_BATCHES that fits) and `precompute` at 224 px, and writes
# $OUT/gpu_check.json (the measurements under "bench") and $OUT/gpu_check.log (OUT defaults to
# ./gpu-check-out), with bench_batch1.json and bench_step.json beside them: four files, as the
# device tool brings back at most 8 (everything else, the junit files, the commands' output and
# the measurements' frames, goes to $build/check). GDLAM_GPU_CHECK_BENCH=0 skips the measurements.
#
# It first checks, within seconds, that a build can work at all (a GPU, nvcc, cmake, ninja, g++,
# the bundle's protoc and mpicc, LibTorch >= 2.11) and stops with one line otherwise. Everything
# fits in GDLAM_GPU_CHECK_LIMIT_S (480 s): the build of the test binaries and the tests come first,
# then gdlam and the measurements, then the rest of the build; a phase that would overrun is cut
# and reported. The tests decide the check: the rest of the build may run out of time (it is
# reported as such in build_rest) but not fail to compile.
#
#   GDLAM_GPU_CHECK_NO_GPU_OK=1      no GPU needed: a dry run on a CPU machine, where the CUDA
#                                    tests run their "GPU" side on the CPU (GDLAM_CUDA_TESTS_ON_CPU=1)
#                                    and the measurements use the CPU
#   GDLAM_GPU_CHECK_CONFIGURE_ONLY=1 stop after the configure
#   GDLAM_GPU_CHECK_FULL_BUILD=0     build only the test binaries
#   GDLAM_TORCH_DIR=<.../share/cmake/Torch>  LibTorch to use instead of the one found
#   GDLAM_GPU_CHECK_PREFIX (/tmp/gdlam-prefix), GDLAM_GPU_CHECK_BUILD_DIR (build-gpu),
#   GDLAM_GPU_BUNDLE (gpu-bundle), GDLAM_GPU_CHECK_ARCH (9.0, Hopper): where things go
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=$(realpath -m "${OUT:-gpu-check-out}")
mkdir -p "$OUT"
limit=${GDLAM_GPU_CHECK_LIMIT_S:-480}
prefix=${GDLAM_GPU_CHECK_PREFIX:-/tmp/gdlam-prefix}
build=$(realpath -m "${GDLAM_GPU_CHECK_BUILD_DIR:-build-gpu}")
bundle=$(realpath -m "${GDLAM_GPU_BUNDLE:-gpu-bundle}")
work=$build/check  # what does not come back: junit files, the commands' output, the measurements' frames
cuda_arch=${GDLAM_GPU_CHECK_ARCH:-9.0}
# The tests that need the GPU, and the attention tests (fused against math attention on the device).
test_regex='^(Cuda|CudaTraining|Attention)\.'
test_targets=(test_cuda test_model)

main() {
  # What the JSON reports; filled in as the phases go.
  ok=false reason="" mode=full phase=checks
  gpu_name="" gpu_driver="" torch_version="" torch_cuda="" torch_dir="" nvcc_version="" cmake_version=""
  t_checks="" t_unpack="" t_configure="" t_build="" t_test="" t_build_all="" build_all="" t_bench=""
  [ "${GDLAM_GPU_CHECK_CONFIGURE_ONLY:-0}" = 1 ] && mode=configure-only
  trap write_json EXIT
  echo "gpu_check: $(date -u +%FT%TZ) on $(hostname), $(nproc) cores, limit ${limit} s, output in $OUT"

  # --- 1. Can a build work here? -------------------------------------------------------------
  local t0=$SECONDS
  [ -d /usr/local/cuda/bin ] && export PATH=$PATH:/usr/local/cuda/bin
  if [ "${GDLAM_GPU_CHECK_NO_GPU_OK:-0}" = 1 ]; then
    export GDLAM_CUDA_TESTS_ON_CPU=${GDLAM_CUDA_TESTS_ON_CPU:-1}
    echo "gpu_check: GDLAM_GPU_CHECK_NO_GPU_OK=1: not asking for a GPU (GDLAM_CUDA_TESTS_ON_CPU=$GDLAM_CUDA_TESTS_ON_CPU)"
  else
    command -v nvidia-smi >/dev/null || fail "nvidia-smi not found: no NVIDIA driver on this machine"
    local smi
    smi=$(nvidia-smi --query-gpu=name,driver_version --format=csv,noheader 2>&1) || fail "nvidia-smi sees no GPU: ${smi//$'\n'/ }"
    [ -n "$smi" ] || fail "nvidia-smi lists no GPU"
    gpu_name=$(head -n 1 <<< "$smi" | cut -d, -f1 | xargs) gpu_driver=$(head -n 1 <<< "$smi" | cut -d, -f2 | xargs)
    echo "gpu_check: GPU $gpu_name, driver $gpu_driver ($(wc -l <<< "$smi") visible)"
  fi
  local tool
  for tool in nvcc cmake ninja g++ python3 tar; do
    command -v "$tool" >/dev/null || fail "$tool not found on PATH$([ "$tool" = nvcc ] && echo ' (nor in /usr/local/cuda/bin)')"
  done
  nvcc_version=$(nvcc --version | sed -n 's/.*release \([0-9.]*\).*/\1/p')
  cmake_version=$(cmake --version | sed -n '1s/cmake version //p')
  echo "gpu_check: nvcc $nvcc_version, cmake $cmake_version, ninja $(ninja --version), $(g++ --version | head -n 1)"
  ver_ge "$cmake_version" 3.25 || fail "cmake $cmake_version is older than 3.25 (CMakeLists.txt)"

  [ -f "$bundle/gdlam-deps.tar.xz" ] || fail "no dependency bundle at $bundle/gdlam-deps.tar.xz (make it with scripts/gpu_bundle.sh)"
  local key
  key=$(cat "$bundle/bundle.key" 2>/dev/null || echo none)
  if [ "$(cat "$prefix/.bundle.key" 2>/dev/null)" != "$key" ]; then
    local tu=$SECONDS
    [ ! -e "$prefix" ] || [ -f "$prefix/.bundle.key" ] || [ -z "$(ls -A "$prefix")" ] ||
      fail "$prefix holds something other than an unpacked bundle: set GDLAM_GPU_CHECK_PREFIX to another folder"
    rm -rf "$prefix" && mkdir -p "$prefix"
    if command -v xz >/dev/null; then
      tar -xJf "$bundle/gdlam-deps.tar.xz" -C "$prefix"
    else # Python reads xz itself
      python3 -c 'import sys, tarfile
t = tarfile.open(sys.argv[1])
t.extractall(sys.argv[2], **({"filter": "fully_trusted"} if hasattr(tarfile, "data_filter") else {}))' "$bundle/gdlam-deps.tar.xz" "$prefix"
    fi || fail "could not unpack $bundle/gdlam-deps.tar.xz into $prefix"
    echo "$key" > "$prefix/.bundle.key"
    t_unpack=$((SECONDS - tu))
    echo "gpu_check: unpacked the bundle into $prefix in ${t_unpack} s"
  else
    t_unpack=0
    echo "gpu_check: bundle already unpacked in $prefix"
  fi
  # shellcheck source=/dev/null
  source "$prefix/env.sh"
  echo "gpu_check: $(ls "$prefix/ld" | wc -l) of $(wc -l < "$prefix/sonames.txt") bundled libraries in use (the machine has the others)"
  local v
  v=$(protoc --version 2>&1) || fail "the bundle's protoc does not run: $v"
  echo "gpu_check: $v"
  v=$(mpicc --showme 2>&1) || fail "the bundle's mpicc does not run: ${v//$'\n'/ }"
  echo "gpu_check: mpicc: $v"

  torch_dir=${GDLAM_TORCH_DIR:-}
  if [ -z "$torch_dir" ]; then
    local d
    for d in /opt/torch/.venv/lib/python3*/site-packages/torch/share/cmake/Torch \
             /opt/gdlam/torch-*/lib/python3*/site-packages/torch/share/cmake/Torch; do
      [ -f "$d/TorchConfig.cmake" ] && { torch_dir=$d; break; }
    done
  fi
  if [ -z "$torch_dir" ]; then # a PyTorch on the PATH's Python, if any
    torch_dir=$(python3 -c 'import torch.utils, os; print(os.path.join(torch.utils.cmake_prefix_path, "Torch"))' 2>/dev/null || true)
  fi
  [ -n "$torch_dir" ] && [ -f "$torch_dir/TorchConfig.cmake" ] ||
    fail "no LibTorch found (looked in /opt/torch/.venv and python3's torch; set GDLAM_TORCH_DIR=<...>/share/cmake/Torch)"
  local tver torch_py
  tver=$(sed -n 's/^set(PACKAGE_VERSION "\(.*\)")/\1/p' "$torch_dir/TorchConfigVersion.cmake")
  ver_ge "$tver" 2.11 || fail "LibTorch $tver in $torch_dir: gdlam needs 2.11 or later"
  torch_py=$torch_dir/../../../version.py # the wheel's version.py says which CUDA it was built for
  torch_version=$(sed -n "s/^__version__ = '\(.*\)'/\1/p" "$torch_py" 2>/dev/null || true)
  torch_cuda=$(sed -n "s/^cuda: .* = '\(.*\)'/\1/p" "$torch_py" 2>/dev/null || true)
  torch_version=${torch_version:-$tver}
  echo "gpu_check: LibTorch $torch_version (CUDA ${torch_cuda:-?}) from $torch_dir"
  [ -z "$torch_cuda" ] || [ "${torch_cuda%%.*}" = "${nvcc_version%%.*}" ] ||
    echo "gpu_check: warning: LibTorch was built for CUDA $torch_cuda, nvcc is $nvcc_version"
  t_checks=$((SECONDS - t0))
  echo "gpu_check: checks passed in ${t_checks} s"

  # --- 2. Configure -----------------------------------------------------------------------------
  phase=configure
  t0=$SECONDS
  export TORCH_CUDA_ARCH_LIST=$cuda_arch
  cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DTorch_DIR="$torch_dir" -DGDLAM_CUDA=ON \
    -DTORCH_CUDA_ARCH_LIST="$cuda_arch" -DCMAKE_CUDA_COMPILER="$(command -v nvcc)" ||
    fail "cmake could not configure (the log above says why)"
  t_configure=$((SECONDS - t0))
  echo "gpu_check: configured in ${t_configure} s; found:"
  grep -E '^(Protobuf_PROTOC_EXECUTABLE|Protobuf_LIBRARY_RELEASE|Protobuf_INCLUDE_DIR|HDF5_C_LIBRARY_hdf5|HDF5_C_INCLUDE_DIR|MPI_C_HEADER_DIR|MPI_mpi_LIBRARY|GDLAM_OPENCV_core|GDLAM_OPENCV_INCLUDE|spdlog_DIR|fmt_DIR|GTest_DIR|nlohmann_json_DIR|Eigen3_DIR|XGBOOST_LIB|NANOFLANN_INCLUDE|CLI11_DIR|Torch_DIR)[:=]' \
    "$build/CMakeCache.txt" | sed 's/^/  /' || true
  if [ "$mode" = configure-only ]; then
    ok=true
    echo "gpu_check: GDLAM_GPU_CHECK_CONFIGURE_ONLY=1: stopping after the configure"
    return 0
  fi

  # --- 3. Build what the tests need, 4. run the tests, 5. build the rest ----------------------------
  phase=build
  t0=$SECONDS
  within "building ${test_targets[*]}" 120 ninja -C "$build" -j"$(nproc)" "${test_targets[@]}" ||
    fail "$(failed_or_late $? "the build of ${test_targets[*]}")"
  t_build=$((SECONDS - t0))
  echo "gpu_check: built ${test_targets[*]} in ${t_build} s"

  phase="test"
  t0=$SECONDS
  export OMP_WAIT_POLICY=PASSIVE # the CPU references: idle OpenMP threads must not spin against the GPU's feeders
  rm -rf "$work/junit" && mkdir -p "$work/junit"
  local names=() name rc test_rc=0 i=0
  mapfile -t names < <(ctest --test-dir "$build" -N -R "$test_regex" | sed -n 's/^ *Test *#[0-9]*: //p')
  [ ${#names[@]} -gt 0 ] || fail "no tests match $test_regex (test_cuda is built only with GDLAM_CUDA=ON)"
  printf '%s\n' "${names[@]}" > "$work/junit/names.txt"
  echo "gpu_check: ${#names[@]} tests: ${names[*]}"
  # One ctest per test: one that runs out of time then costs only its own result.
  for name in "${names[@]}"; do
    i=$((i + 1)) rc=0
    within "$name" 30 ctest --test-dir "$build" --output-on-failure -R "^${name//./\\.}\$" \
      --output-junit "$work/junit/$i.xml" || rc=$?
    [ "$rc" -eq 0 ] || test_rc=$rc
    if [ "$rc" -eq 124 ]; then echo "$name" > "$work/junit/timed-out.txt"; break; fi
  done
  t_test=$((SECONDS - t0))
  echo "gpu_check: tests ran in ${t_test} s (last failing ctest exit status: $test_rc)"
  [ "$test_rc" -ne 124 ] || reason="$(failed_or_late 124 "the tests")"

  if [ "${GDLAM_GPU_CHECK_FULL_BUILD:-1}" != 0 ]; then
    phase="build-all"
    t0=$SECONDS
    local build_rc=0
    # gdlam itself first: the measurements need it; the rest of the build after them.
    within "building gdlam" 15 ninja -C "$build" -j"$(nproc)" gdlam || build_rc=$?
    if [ "$build_rc" -eq 0 ] && [ "${GDLAM_GPU_CHECK_BENCH:-1}" != 0 ]; then
      phase=bench
      local tb=$SECONDS
      measure || true
      t_bench=$((SECONDS - tb))
      phase="build-all"
    fi
    [ "$build_rc" -ne 0 ] || within "building everything else" 15 ninja -C "$build" -j"$(nproc)" || build_rc=$?
    case $build_rc in 0) build_all=ok ;; 124) build_all=out-of-time ;; *) build_all=failed ;; esac
    t_build_all=$((SECONDS - t0 - ${t_bench:-0}))  # the build's own seconds, the measurements' apart
    echo "gpu_check: the rest of the build: $build_all in ${t_build_all} s"
  fi

  phase="done"
  if [ "$test_rc" -ne 0 ]; then reason=${reason:-"tests failed or did not run (ctest exit status $test_rc)"}
  elif [ "$build_all" = failed ]; then reason="the tests passed but the rest of the build failed"
  else ok=true  # out-of-time: the rest of the build is reported (build_rest), the tests decide
  fi
}

# The GPU measurements (DESIGN 2; docs/gpu.md): the paper's step in bf16 at batch 1 (the forward of
# one pair) and at the largest batch of GDLAM_GPU_CHECK_BENCH_BATCHES that fits, in each mode, and
# the paper tokenizer's precompute rate at 224 px in bf16. Each writes its JSON under $OUT, its output to the log;
# a measurement that fails or runs out of time is reported, not fatal (the tests decide the check).
measure() {
  local g=$build/bin/gdlam dev=cuda b tmp=$work/bench
  [ -n "$gpu_name" ] || dev=cpu # the dry run of GDLAM_GPU_CHECK_NO_GPU_OK=1
  rm -rf "$tmp" && mkdir -p "$tmp"
  within "bench step at batch 1" 15 "$g" bench step --config configs/paper.pbtxt --device $dev --precision bf16 \
    --batch 1 --steps 5 --modes pixels --json "$OUT/bench_batch1.json" > "$tmp/bench_batch1.txt" 2>&1 ||
    echo "gpu_check: bench step at batch 1 failed: $(tail -n 2 "$tmp/bench_batch1.txt")"
  cat "$tmp/bench_batch1.txt"
  for b in ${GDLAM_GPU_CHECK_BENCH_BATCHES:-128 64 32 16}; do  # the first that fits
    if within "bench step at batch $b" 15 "$g" bench step --config configs/paper.pbtxt --device $dev --precision bf16 \
         --batch "$b" --steps 3 --modes cache,cache+ckpt,pixels --json "$OUT/bench_step.json" > "$tmp/bench_step.txt" 2>&1; then
      cat "$tmp/bench_step.txt"
      break
    fi
    echo "gpu_check: bench step at batch $b did not run: $(tail -n 1 "$tmp/bench_step.txt")"
    [ $((limit - SECONDS)) -gt 60 ] || break
  done
  within "synth for precompute" 15 "$g" synth --config configs/paper.pbtxt --out "$tmp/frames" --log-level warn \
    --set synth.num_episodes=${GDLAM_GPU_CHECK_PRECOMPUTE_EPISODES:-16} --set synth.episode_length=64 > /dev/null &&
  within "precompute" 15 "$g" precompute --config configs/paper.pbtxt --data "$tmp/frames" --out "$tmp/cache" \
    --device $dev --precision bf16 --batch 64 --log-level warn > "$work/precompute.txt" 2>&1 ||
    echo "gpu_check: precompute failed: $(tail -n 2 "$work/precompute.txt" 2>/dev/null)"
  cat "$work/precompute.txt" 2>/dev/null || true
  rm -rf "$tmp"
}

# Runs a command with what is left of the time limit, less a reserve for what comes after it.
within() { # <what> <seconds to keep for later> <command...>
  local what=$1 keep=$2 left rc=0
  shift 2
  left=$((limit - SECONDS - keep))
  [ "$left" -gt 10 ] || { echo "gpu_check: no time left for $what"; return 124; }
  timeout --signal=TERM --kill-after=10 "$left" "$@" || rc=$?
  [ "$rc" -ne 124 ] || echo "gpu_check: $what ran out of time (${left} s)"
  return "$rc"
}

failed_or_late() { # <exit status> <what>
  if [ "$1" -eq 124 ]; then echo "$2 ran out of time (GDLAM_GPU_CHECK_LIMIT_S=$limit)"; else echo "$2 failed"; fi
}

ver_ge() { [ "$(printf '%s\n%s\n' "$2" "$1" | sort -V | head -n 1)" = "$2" ]; } # $1 >= $2

fail() {
  reason=$1
  echo "gpu_check: FAILED ($phase): $1" >&2
  exit 1
}

write_json() {
  local rc=$?
  trap - EXIT
  [ "$ok" = true ] || [ -n "$reason" ] || reason="stopped in the $phase phase (exit status $rc)"
  OK=$ok REASON=$reason MODE=$mode PHASE=$phase GPU_NAME=$gpu_name GPU_DRIVER=$gpu_driver \
  TORCH_VERSION=$torch_version TORCH_CUDA=$torch_cuda TORCH_DIR=$torch_dir NVCC=$nvcc_version \
  CMAKE=$cmake_version T_CHECKS=$t_checks T_UNPACK=$t_unpack T_CONFIGURE=$t_configure T_BUILD=$t_build \
  T_TEST=$t_test T_BUILD_ALL=$t_build_all BUILD_ALL=$build_all T_BENCH=$t_bench T_TOTAL=$SECONDS OUT_DIR=$OUT WORK_DIR=$work \
  JUNIT=$work/junit LIMIT=$limit NO_GPU_OK=${GDLAM_GPU_CHECK_NO_GPU_OK:-0} \
  python3 - "$OUT/gpu_check.json" <<'EOF' || { [ $? -eq 3 ] || echo "gpu_check: could not write $OUT/gpu_check.json" >&2; [ "$rc" -ne 0 ] || rc=1; }
import datetime, json, os, socket, sys
import xml.etree.ElementTree as ET
e = os.environ
num = lambda k: int(e[k]) if e.get(k, "").isdigit() else None
tests = []
jdir = e["JUNIT"]
if e["PHASE"] in ("test", "build-all", "done") and os.path.exists(os.path.join(jdir, "names.txt")):
    results = {}
    for f in os.listdir(jdir):
        if f.endswith(".xml"):
            for case in ET.parse(os.path.join(jdir, f)).getroot().iter("testcase"):
                status = {"run": "pass", "fail": "fail"}.get(case.get("status"), "skip")
                if case.find("failure") is not None:
                    status = "fail"
                elif case.find("skipped") is not None:
                    status = "skip"
                results[case.get("name")] = (status, round(float(case.get("time") or 0), 3))
    late = open(os.path.join(jdir, "timed-out.txt")).read().split() if os.path.exists(os.path.join(jdir, "timed-out.txt")) else []
    for name in open(os.path.join(jdir, "names.txt")).read().split():
        status, seconds = results.get(name, ("timeout" if name in late else "not-run", None))
        tests.append({"name": name, "status": status, "seconds": seconds})
count = {s: sum(t["status"] == s for t in tests) for s in ("pass", "fail", "skip", "timeout", "not-run")}
# The measurements, as their commands wrote them (absent when they did not run).
bench = {}
for key, name in (("step_batch1", "bench_batch1.json"), ("step", "bench_step.json")):
    path = os.path.join(e["OUT_DIR"], name)
    if os.path.exists(path):
        bench[key] = json.load(open(path))
pre = os.path.join(e["WORK_DIR"], "precompute.txt")
if os.path.exists(pre):
    import re
    m = re.search(r"\(([0-9]+) frames in ([0-9.]+) s, ([0-9.]+) frames/s", open(pre).read())
    if m:
        bench["precompute"] = {"frames": int(m.group(1)), "seconds": float(m.group(2)), "frames_per_s": float(m.group(3))}
ok = e["OK"] == "true"
reason = e["REASON"]
if ok and e["MODE"] == "full":
    # On a GPU machine a skipped CUDA test means the GPU was not used: not a pass.
    if not tests:
        ok, reason = False, "no tests ran"
    elif count["fail"] or count["timeout"] or count["not-run"]:
        ok, reason = False, f"{count['fail']} test(s) failed, {count['timeout']} ran out of time, {count['not-run']} did not run"
    elif count["skip"] and e["NO_GPU_OK"] != "1":
        ok, reason = False, f"{count['skip']} test(s) skipped (no usable GPU?)"
report = {
    "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    "host": socket.gethostname(),
    "mode": e["MODE"],
    "ok": ok,
    "reason": reason or None,
    "stopped_in": None if e["PHASE"] == "done" or (ok and e["MODE"] != "full") else e["PHASE"],
    "gpu": {"name": e["GPU_NAME"] or None, "driver": e["GPU_DRIVER"] or None},
    "torch": {"version": e["TORCH_VERSION"] or None, "cuda": e["TORCH_CUDA"] or None, "dir": e["TORCH_DIR"] or None},
    "nvcc": e["NVCC"] or None,
    "cmake": e["CMAKE"] or None,
    "limit_seconds": num("LIMIT"),
    "seconds": {"checks": num("T_CHECKS"), "unpack": num("T_UNPACK"), "configure": num("T_CONFIGURE"),
                "build": num("T_BUILD"), "test": num("T_TEST"), "build_rest": num("T_BUILD_ALL"), "bench": num("T_BENCH"),
                "total": num("T_TOTAL")},
    "build_seconds": None if num("T_BUILD") is None else num("T_BUILD") + (num("T_BUILD_ALL") or 0),  # both builds
    "test_seconds": num("T_TEST"),
    "build_rest": e["BUILD_ALL"] or None,
    "counts": count,
    "tests": tests,
    "bench": bench,
}
with open(sys.argv[1], "w") as f:
    json.dump(report, f, indent=2)
    f.write("\n")
print(f"gpu_check: {'OK' if ok else 'NOT OK'}" + (f" ({reason})" if reason and not ok else "") +
      f": {count['pass']} passed, {count['fail']} failed, {count['skip']} skipped, {count['timeout'] + count['not-run']} not finished; wrote {sys.argv[1]}")
sys.exit(0 if ok else 3)
EOF
  echo "gpu_check: phases (s): checks ${t_checks:-} unpack ${t_unpack:-} configure ${t_configure:-} build ${t_build:-} test ${t_test:-} rest-of-build ${t_build_all:-}; total $SECONDS"
  exit "$rc"
}

# Everything into the log as well as to the terminal.
main 2>&1 | tee "$OUT/gpu_check.log"
