#!/usr/bin/env bash
# Installs what gdlam builds against (DESIGN.md section 4): Debian 12 packages, and LibTorch from
# the pinned PyTorch wheel (the GPU machines' version) in its own virtual environment; then checks
# that LibTorch's matmul runs at an optimized BLAS's rate. Idempotent: when everything is present
# it only re-checks.
set -euo pipefail
cd "$(dirname "$0")/.."

# package -> why it is needed
packages=(
  build-essential cmake ninja-build pkg-config   # compiler and build system
  python3 python3-venv        # the virtual environment that holds the PyTorch wheel (LibTorch)
  libopenblas-openmp-dev      # OpenBLAS, measured against the wheel's MKL (bench_matmul)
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
  iproute2 util-linux         # the multi-host tests: network namespaces (ip), their hostnames (unshare)
  slurmctld slurmd slurm-client munge  # the Slurm test: a one-node cluster (tests/slurm/)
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

# LibTorch: the PyPI wheel of PyTorch carries the official LibTorch (headers, CMake config, CPU and
# CUDA libraries, and the CUDA runtime libraries as its dependencies). Pinned to the GPU machines'
# version so that one code base builds on both. GDLAM_TORCH_VENV moves it (cmake: same variable).
torch_version=2.11.0
venv=${GDLAM_TORCH_VENV:-/opt/gdlam/torch-$torch_version}
marker="$venv/.gdlam-torch-$torch_version"
if [ ! -f "$marker" ]; then
  echo "setup: installing PyTorch $torch_version (LibTorch) into $venv (about 4.5 GB, once)"
  py=/usr/bin/python3
  [ -x "$py" ] || py=$(command -v python3)
  mkdir -p "$(dirname "$venv")"
  [ -x "$venv/bin/pip" ] || "$py" -m venv "$venv" || { echo "setup: FAILED: could not create the virtual environment $venv" >&2; exit 1; }
  "$venv/bin/pip" install -q --disable-pip-version-check "torch==$torch_version" >/tmp/gdlam-pip.log 2>&1 || {
    tail -n 20 /tmp/gdlam-pip.log >&2
    echo "setup: FAILED: pip could not install torch==$torch_version (full log: /tmp/gdlam-pip.log)" >&2; exit 1; }
  touch "$marker"
  echo "setup: PyTorch $torch_version installed"
fi
torch_prefix=$(ls -d "$venv"/lib/python3*/site-packages/torch | head -n 1)

# Measure what LibTorch actually gets: a 512x512 float matmul on one thread must reach 20 GFLOP/s
# (a reference BLAS: about 5). The probe is compiled once (LibTorch headers are slow) and cached.
probe_dir=build/setup
probe="$probe_dir/blas_probe"
if [ ! -x "$probe" ] || [ scripts/blas_probe.cpp -nt "$probe" ] || [ "$marker" -nt "$probe" ]; then
  echo "setup: compiling the BLAS probe against LibTorch (once, about a minute)"
  mkdir -p "$probe_dir"
  g++ -std=c++17 -O2 -D_GLIBCXX_USE_CXX11_ABI=1 scripts/blas_probe.cpp -o "$probe.tmp" \
    -isystem "$torch_prefix/include" -isystem "$torch_prefix/include/torch/csrc/api/include" \
    -L"$torch_prefix/lib" -Wl,-rpath,"$torch_prefix/lib" -Wl,--no-as-needed -ltorch -ltorch_cpu -lc10
  mv "$probe.tmp" "$probe"
fi
# The machine is shared: a busy neighbour can halve one measurement, so take the best of three.
for attempt in 1 2 3; do
  "$probe" 20 && exit 0
  [ $attempt -lt 3 ] && { echo "setup: retrying the BLAS measurement (the machine may be busy)"; sleep 2; }
done
echo "setup: FAILED: LibTorch matmul stays below 20 GFLOP/s on one thread (see the BLAS it reports above)" >&2
exit 1
