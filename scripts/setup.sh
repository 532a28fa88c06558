#!/usr/bin/env bash
# Installs the Debian 12 packages gdlam builds against (DESIGN.md section 4) and checks that
# LibTorch runs on an optimized BLAS. Idempotent: when everything is present it only re-checks.
set -euo pipefail
cd "$(dirname "$0")/.."

# package -> why it is needed
packages=(
  build-essential cmake ninja-build pkg-config   # compiler and build system
  libtorch-dev                # LibTorch 1.13: the model (DESIGN 5)
  libopenblas0-openmp         # optimized BLAS: the reference BLAS libtorch-dev pulls in is ~16x slower
  libopenmpi-dev openmpi-bin  # coordinator <-> workers, gradient allreduce (DESIGN 2)
  libprotobuf-dev protobuf-compiler  # config schema and messages (proto/)
  libeigen3-dev               # PCA / least squares in eval
  libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev libopencv-videoio-dev  # synth rendering, video ingest
  libhdf5-dev zlib1g-dev      # episode store (DESIGN 6)
  libspdlog-dev               # logging
  libgtest-dev libgmock-dev   # tests
  nlohmann-json3-dev          # safetensors headers
  libxgboost-dev              # DCI boosted trees (eval)
  libnanoflann-dev            # KSG nearest neighbours (eval)
  libcli11-dev                # the gdlam command line
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done

if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${#missing[@]} missing Debian package(s): ${missing[*]}"
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || { echo "setup: FAILED: not root and no sudo; install as root: apt-get install ${missing[*]}" >&2; exit 1; }
    SUDO="sudo"
  fi
  $SUDO apt-get update -qq || { echo "setup: FAILED: apt-get update could not reach the Debian archive" >&2; exit 1; }
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/tmp/gdlam-apt.log 2>&1 || {
    tail -n 20 /tmp/gdlam-apt.log >&2
    echo "setup: FAILED: apt-get install failed (full log: /tmp/gdlam-apt.log)" >&2; exit 1; }
  echo "setup: packages installed"
else
  echo "setup: all ${#packages[@]} Debian packages already installed"
fi

# The BLAS alternative must point at OpenBLAS, not the reference implementation.
blas=$(readlink -f /usr/lib/x86_64-linux-gnu/libblas.so.3 || true)
case "$blas" in
  *openblas*) ;;
  *) echo "setup: libblas.so.3 resolves to '$blas', switching the alternative to OpenBLAS"
     update-alternatives --set libblas.so.3-x86_64-linux-gnu /usr/lib/x86_64-linux-gnu/openblas-openmp/libblas.so.3 ;;
esac

# Measure what LibTorch actually gets: a 512x512 float matmul on one thread must reach 20 GFLOP/s
# (reference BLAS: about 5). The probe is compiled once (LibTorch headers are slow) and cached.
probe_dir=build/setup
probe="$probe_dir/blas_probe"
if [ ! -x "$probe" ] || [ scripts/blas_probe.cpp -nt "$probe" ]; then
  echo "setup: compiling the BLAS probe against LibTorch (once, about a minute)"
  mkdir -p "$probe_dir"
  g++ -std=c++17 -O2 scripts/blas_probe.cpp -o "$probe.tmp" \
    -I/usr/include/torch/csrc/api/include -ltorch -ltorch_cpu -lc10 -Wl,--no-as-needed
  mv "$probe.tmp" "$probe"
fi
# The machine is shared: a busy neighbour can halve one measurement, so take the best of three.
for attempt in 1 2 3; do
  "$probe" 20 && exit 0
  [ $attempt -lt 3 ] && { echo "setup: retrying the BLAS measurement (the machine may be busy)"; sleep 2; }
done
echo "setup: FAILED: LibTorch matmul stays below 20 GFLOP/s on one thread; is libopenblas0-openmp the active libblas.so.3? (update-alternatives --display libblas.so.3-x86_64-linux-gnu)" >&2
exit 1
