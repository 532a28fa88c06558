#!/usr/bin/env bash
# Packs what a GPU machine lacks to build gdlam into one archive: the GPU machines have g++, nvcc,
# cmake, ninja and their own LibTorch, but no package registry and none of the Debian packages of
# scripts/setup.sh. Runs here (Debian 12, root, the Debian archive reachable) and writes
#   gpu-bundle/gdlam-deps.tar.xz  a /usr tree that works wherever it is unpacked: source its env.sh
#   gpu-bundle/packages.txt       the Debian packages (name=version) it was made from
#   gpu-bundle/bundle.key         what it was made from, so that an unchanged bundle is not rebuilt
# scripts/gpu_check.sh unpacks it on the GPU machine. The bundle and the tracked source must stay
# within 50 MB together. Idempotent: when the resolved package versions and this script are
# unchanged it only re-measures. GDLAM_GPU_BUNDLE moves the output folder; GDLAM_GPU_BUNDLE_WORK
# the downloads and the staging tree (default /var/tmp/gdlam-gpu-bundle, kept between runs).
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
out=$(realpath -m "${GDLAM_GPU_BUNDLE:-gpu-bundle}")
work=${GDLAM_GPU_BUNDLE_WORK:-/var/tmp/gdlam-gpu-bundle}
budget=50000000 # bytes, the bundle and `git ls-files` together
arch=x86_64-linux-gnu
archive=gdlam-deps.tar.xz

log() { echo "gpu_bundle: $*"; }
die() { echo "gpu_bundle: FAILED: $*" >&2; exit 1; }

# --- What goes in ---------------------------------------------------------------------------------
# What gdlam builds against (scripts/setup.sh): shipped whole, less docs and unused static libraries.
wanted=(libprotobuf-dev protobuf-compiler libopenmpi-dev openmpi-bin libeigen3-dev
        libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev libopencv-videoio-dev
        libhdf5-dev zlib1g-dev libspdlog-dev libfmt-dev libgtest-dev libgmock-dev nlohmann-json3-dev
        libxgboost-dev libnanoflann-dev libcli11-dev)
# Also shipped whole, for more than their libraries: the link names and the h5cc wrapper behind
# FindHDF5's answer (-lcrypto -lcurl -lsz), Open MPI's and PMIx's plugins, help and wrapper files.
whole=(libssl-dev libcurl4-openssl-dev libaec-dev hdf5-helpers libopenmpi3 openmpi-common libpmix2)
# On every glibc Linux with a C and C++ compiler, under the same sonames: never shipped.
base=(libc6 libc6-dev libc-dev-bin libc-bin linux-libc-dev libcrypt1 libcrypt-dev libgcc-s1
      gcc-12-base libstdc++6 libstdc++-12-dev libgcc-12-dev gcc-12 g++-12 cpp-12 gcc g++ cpp binutils
      libgomp1 libatomic1 libquadmath0 libasan8 libtsan2 liblsan0 libubsan1 libitm1 libcc1-0
      debconf dpkg perl-base tzdata sensible-utils)
# Dependencies the build never uses: neither downloaded nor shipped (OpenCV's DICOM and camera -dev
# packages, the Fortran compiler of Open MPI's Fortran wrappers, ssh for launches on other hosts,
# the interpreters of autotools and helper scripts).
unused=(libgdcm-dev libgphoto2-dev gfortran-12 openssh-client perl python3)
# Libraries that gdlam links and loads but never calls: what OpenCV's imgcodecs and videoio reach
# GDAL, DICOM, FFmpeg, GStreamer, cameras and OpenGL through, and HDF5's S3 driver (curl, OpenSSL).
# Shipped as stubs with the same soname, symbols and symbol versions, whose functions abort naming
# themselves: the real ones and their dependencies are about 250 MB more. (OpenEXR stays real:
# imgcodecs calls it while it loads.)
stubbed=(libgdal32 libgdcm3.0 libavcodec59 libavformat59 libavutil57 libswscale6
         libgstreamer1.0-0 libgstreamer-plugins-base1.0-0 libglib2.0-0 libgphoto2-6 libgphoto2-port12
         libdc1394-25 libglx0 libcurl4 libssl3)
# Stub functions that OpenCV calls on its way to PNG and JPEG, which return instead of aborting.
stub_noop=(GDALAllRegister)
# Files of shipped packages that the build does not use (paths relative to the prefix): docs,
# Fortran bindings, Java bindings, libtool archives, Open MPI's plugins for InfiniBand, UCX, OFI
# and PSM fabrics and for OpenSHMEM (one node uses shared memory and TCP), Open MPI's OpenSHMEM.
drop_re='^usr/share/(doc|man|info|lintian|locale|bug|bash-completion|javascript)/|^usr/src/|\.la$|\.jar$'
drop_re+='|fortran|\.mod$|libmpi_(mpifh|usempi|java)|/openmpi3/mca_[a-z]+_(ucx|ofi|openib|psm2?|usnic|verbs)\.so$'
drop_re+='|/openmpi3/mca_(atomic|memheap|scoll|spml|sshmem)_|liboshmem|libmca_common_(ucx|ofi|verbs)|/bin/(osh|shmem)'
# Static libraries are dropped too, except GoogleTest's: it ships only those.
keep_static_re='/libg(test|mock)(_main)?\.a$'

for tool in apt-get apt-cache dpkg-deb dpkg-query readelf gcc xz tar sha256sum realpath git; do
  command -v "$tool" >/dev/null || die "$tool not found (this script runs on Debian 12)"
done

# --- 1. Resolve the packages ----------------------------------------------------------------------
# apt's own resolver, run against a status file that says only the base, unused and stubbed packages
# are installed: it then picks what a real install would (first alternatives, no Recommends) and pulls
# nothing for those. They are listed without dependencies and as held; held, apt takes them as given
# (merely installed, it would "upgrade" them to the archive's build of the same version).
mkdir -p "$work/debs" "$work/stage" "$out"
policy=$(apt-cache policy "${wanted[0]}" 2>/dev/null)
if [[ $policy != *"Candidate: "[0-9]* ]]; then
  log "no package lists; running apt-get update"
  apt-get update -qq || die "apt-get update could not reach the Debian archive"
fi
status=$work/status
taken=("${base[@]}" "${unused[@]}" "${stubbed[@]}")
apt-cache show --no-all-versions "${taken[@]}" 2>/dev/null |
  awk -v RS= '{ n = split($0, l, "\n"); for (i = 1; i <= n; i++) if (l[i] ~ /^(Package|Version|Architecture|Multi-Arch|Provides):/) print l[i]
               print "Status: hold ok installed\n" }' > "$status" || true
for p in "${taken[@]}"; do
  grep -qx "Package: $p" "$status" || die "$p is not in the package lists (apt-get update, or a renamed package: edit the lists above)"
done
apt-get -s -q -o Dir::State::status="$status" -o Debug::NoLocking=1 -o APT::Install-Recommends=false \
  -o APT::Install-Suggests=false install "${wanted[@]}" "${whole[@]}" > "$work/resolve.txt" 2>&1 || {
  tail -n 20 "$work/resolve.txt" >&2; die "apt could not resolve the packages (full output: $work/resolve.txt)"; }
! grep -E '^Inst [^ ]+ \[' "$work/resolve.txt" >&2 || die "apt wants to upgrade packages taken as installed (above)"
{
  awk '/^Inst /{ print $2 "=" substr($3, 2) }' "$work/resolve.txt"
  for p in "${stubbed[@]}"; do echo "$p=$(grep -x -A1 "Package: $p" "$status" | sed -n 's/^Version: //p')"; done
} | sort -u > "$work/packages.txt"
key=$( { cat "$work/packages.txt"; sha256sum < "$0"; } | sha256sum | cut -c1-16)

report_size() {
  local src bundle total
  src=$( (git -C "$repo" ls-files -z | xargs -0 du -cb 2>/dev/null || true) | awk '$2 == "total" { s += $1 } END { print s + 0 }')
  bundle=$(du -cb "$out/$archive" "$out/packages.txt" "$out/bundle.key" | tail -n 1 | cut -f1)
  total=$((src + bundle))
  log "bundle $((bundle / 1000)) kB + tracked source $((src / 1000)) kB = $((total / 1000)) kB (budget $((budget / 1000)) kB)"
  [ "$total" -le "$budget" ] || die "over the 50 MB budget by $(((total - budget) / 1000)) kB: ship fewer packages or stub more"
}
if [ -f "$out/$archive" ] && [ "$(cat "$out/bundle.key" 2>/dev/null)" = "$key" ]; then
  log "up to date ($(wc -l < "$work/packages.txt") packages, key $key)"
  report_size
  exit 0
fi
log "$(wc -l < "$work/packages.txt") packages to bundle (key $key)"

# --- 2. Download and unpack each package into its own folder (both kept between runs) --------------
declare -A want_deb=()
missing=()
while IFS='=' read -r name version; do
  deb="${name}_${version//:/%3a}_"
  match=("$work/debs/$deb"*.deb)
  if [ -e "${match[0]}" ]; then want_deb[$(basename "${match[0]}")]=1; else missing+=("$name=$version"); fi
done < "$work/packages.txt"
if [ ${#missing[@]} -gt 0 ]; then
  log "downloading ${#missing[@]} package(s)"
  (cd "$work/debs" && apt-get download -q -o APT::Sandbox::User=root "${missing[@]}" > "$work/download.txt" 2>&1) || {
    tail -n 20 "$work/download.txt" >&2; die "apt-get download failed (full output: $work/download.txt)"; }
fi
declare -A stage_of=() # package name -> its unpacked folder
while IFS='=' read -r name version; do
  match=("$work/debs/${name}_${version//:/%3a}_"*.deb)
  [ -e "${match[0]}" ] || die "no .deb for $name=$version after the download"
  want_deb[$(basename "${match[0]}")]=1
  dir=$work/stage/$(basename "${match[0]}" .deb)
  if [ ! -d "$dir" ]; then
    rm -rf "$dir.tmp" "$dir.control"
    dpkg-deb -x "${match[0]}" "$dir.tmp"
    dpkg-deb -e "${match[0]}" "$dir.control"
    # Merge /lib into /usr/lib as a merged-/usr system has it, so that every library has one path.
    for d in lib bin sbin; do
      if [ -d "$dir.tmp/$d" ] && [ ! -L "$dir.tmp/$d" ]; then
        mkdir -p "$dir.tmp/usr/$d" && cp -a "$dir.tmp/$d/." "$dir.tmp/usr/$d/" && rm -rf "${dir:?}.tmp/$d"
      fi
    done
    mv "$dir.tmp" "$dir"
  fi
  stage_of[$name]=$dir
done < "$work/packages.txt"
for f in "$work"/debs/*.deb; do # forget versions no longer wanted
  [ -e "$f" ] || continue
  b=$(basename "$f")
  [ -n "${want_deb[$b]:-}" ] || rm -rf "$f" "$work/stage/${b%.deb}" "$work/stage/${b%.deb}.control"
done

# --- 3. Assemble the prefix -----------------------------------------------------------------------
prefix=$work/prefix
rm -rf "$prefix"
mkdir -p "$prefix/usr/lib/$arch"
ln -s usr/lib "$prefix/lib" # absolute links to /lib/... keep resolving
for p in "${wanted[@]}" "${whole[@]}"; do
  [ -n "${stage_of[$p]:-}" ] || die "$p was not resolved"
  cp -a "${stage_of[$p]}/." "$prefix/"
done
(cd "$prefix" && find . \( -type f -o -type l \) -printf '%P\n' |
  { grep -E "$drop_re|\.a\$" || true; } | { grep -vE "$keep_static_re" || true; } | xargs -r -d '\n' rm -f)

declare -A is_stubbed=() is_base=() have=() stubs=()
for p in "${stubbed[@]}"; do is_stubbed[${stage_of[$p]}]=1; done
# Sonames the machine has anyway: those of the base packages (all installed here).
while read -r f; do is_base[$(basename "$f")]=1; done < <(dpkg-query -L "${base[@]}" 2>/dev/null | grep -E '\.so(\.[0-9]+)*$')
is_base[ld-linux-x86-64.so.2]=1
# Libraries in the packages, by file name; ones in the main library folder first.
declare -A lib_in_stage=()
while read -r f; do
  b=$(basename "$f")
  [ -z "${lib_in_stage[$b]:-}" ] || [[ $f == */usr/lib/$arch/$b ]] && lib_in_stage[$b]=$f
done < <(find "$work"/stage/*/usr/lib -name 'lib*.so*' \( -type f -o -type l \) 2>/dev/null)
while read -r f; do have[$(basename "$f")]=1; done < <(find "$prefix/usr/lib" -name 'lib*.so*' \( -type f -o -type l \))

is_elf() { [ -f "$1" ] && [ "$(head -c 4 "$1" | od -An -c | tr -d ' \n')" = '177ELF' ]; }

# Where a link points, as a path relative to its root (absolute targets are inside the root too).
link_target() { # <path relative to a root> <root>
  local t
  t=$(readlink "$2/$1")
  case $t in
    /lib/* | /bin/* | /sbin/*) t=/usr$t ;;
    /*) ;;
    *) t=/$(dirname "$1")/$t ;;
  esac
  realpath -m -s "$t" | sed 's|^/||'
}

# A stub of a shared library: its soname, its exported functions (which abort), data objects of
# the same sizes (zeros), and its symbol versions, so that the linker and the loader accept it.
# Weak symbols (C++ templates and inline functions, which every user has its own copy of) and
# names that a real library also exports are left out: whichever the loader saw first would
# answer for both.
make_stub() { # <real library> <stub to write> <file of names real libraries export>
  local real=$1 dest=$2 soname tmp
  soname=$(readelf -d "$real" | sed -n 's/.*(SONAME).*\[\(.*\)\]/\1/p')
  tmp=$work/stub.$$
  mkdir -p "$tmp"
  readelf --dyn-syms -W "$real" | awk -v soname="$soname" -v c="$tmp/stub.c" -v map="$tmp/stub.map" -v noop=" ${stub_noop[*]} " '
    function hex(s,   i, v) { v = 0; for (i = 3; i <= length(s); i++) v = v * 16 + index("0123456789abcdef", substr(s, i, 1)) - 1; return v }
    FILENAME != "-" { taken[$1] = 1; next }
    FNR == 1 { printf "#include <stdio.h>\n#include <stdlib.h>\n" > c
               printf "static void called(const char *f) { fprintf(stderr, \"%s is a link stub (scripts/gpu_bundle.sh): %%s() was called\\n\", f); abort(); }\n", soname > c }
    $1 ~ /^[0-9]+:$/ && $7 == "ABS" && $4 == "OBJECT" { vers[$8] = 1; next }  # a version definition
    $1 ~ /^[0-9]+:$/ && $7 != "UND" && $5 == "GLOBAL" {
      name = $8; ver = ""
      if (index(name, "@@")) { ver = substr(name, index(name, "@@") + 2); name = substr(name, 1, index(name, "@@") - 1) }
      else if (index(name, "@")) next                                # older versions: never linked against
      if (name ~ /^(_init|_fini|_edata|_end|__bss_start)$/ || name in seen || name in taken) next
      seen[name] = 1; n++
      size = ($3 ~ /^0x/) ? hex($3) : $3 + 0; if (size < 1) size = 1
      if ($4 == "OBJECT") printf "char s%d[%d] __asm__(\"%s\") __attribute__((aligned(16)));\n", n, size, name > c
      else if ($4 == "TLS") printf "__thread char s%d[%d] __asm__(\"%s\") __attribute__((aligned(16)));\n", n, size, name > c
      else if (index(noop, " " name " ")) printf "void s%d(void) __asm__(\"%s\"); void s%d(void) {}\n", n, name, n > c
      else printf "void s%d(void) __asm__(\"%s\"); void s%d(void) { called(\"%s\"); }\n", n, name, n, name > c
      if (ver != "") { vers[ver] = 1; members[ver] = members[ver] "\"" name "\"; " }
    }
    END { first = 1
          for (v in vers) { if (v == soname) continue
                            printf "%s { %s%s%s};\n", v, members[v] != "" ? "global: " : "", members[v], first ? "local: *; " : "" > map
                            first = 0 } }' "$3" -
  local flags=()
  [ -s "$tmp/stub.map" ] && flags=("-Wl,--version-script=$tmp/stub.map")
  gcc -shared -fPIC -O0 -w -o "$dest" "$tmp/stub.c" -Wl,-soname,"$soname" "${flags[@]}" ||
    die "could not build the stub of $real"
  rm -rf "$tmp"
}

queue=() # ELF files whose libraries are still to be found
# Copy one path (relative to the prefix) from the package folder that has it, following links; a
# library of a stubbed package becomes a stub.
bring() { # <path relative to the prefix> [package folder to look in first]
  local rel=$1 src=${2:-} d
  [ -e "$prefix/$rel" ] && return 0
  if [ -z "$src" ] || { [ ! -e "$src/$rel" ] && [ ! -L "$src/$rel" ]; }; then
    src=""
    for d in "$work"/stage/*/; do
      d=${d%/}
      [[ $d == *.control ]] && continue
      if [ -e "$d/$rel" ] || [ -L "$d/$rel" ]; then src=$d; break; fi
    done
    [ -n "$src" ] || return 1
  fi
  mkdir -p "$prefix/$(dirname "$rel")"
  if [ -L "$src/$rel" ]; then
    cp -a "$src/$rel" "$prefix/$rel"
    bring "$(link_target "$rel" "$src")" "$src" || return 1
  elif [ -n "${is_stubbed[$src]:-}" ] && is_elf "$src/$rel"; then
    stubs[$rel]=$src/$rel # made once every real library is in
  else
    cp -a "$src/$rel" "$prefix/$rel"
    is_elf "$prefix/$rel" && queue+=("$prefix/$rel")
  fi
  have[$(basename "$rel")]=1
}

# Links whose targets are in other packages (libfoo.so -> libfoo.so.1.2 of the runtime package).
while read -r l; do
  [ -e "$prefix/$l" ] || bring "$(link_target "$l" "$prefix")" || true
done < <(cd "$prefix" && find . -type l -printf '%P\n')
# Every library that a shipped program or library needs, transitively.
while read -r f; do is_elf "$f" && queue+=("$f"); done < <(find "$prefix" -type f)
unresolved=()
while [ ${#queue[@]} -gt 0 ]; do
  f=${queue[-1]}
  unset 'queue[-1]'
  for soname in $(readelf -d "$f" 2>/dev/null | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p'); do
    [ -n "${have[$soname]:-}" ] || [ -n "${is_base[$soname]:-}" ] && continue
    if [ -n "${lib_in_stage[$soname]:-}" ]; then
      s=${lib_in_stage[$soname]#"$work"/stage/}
      bring "${s#*/}" "$work/stage/${s%%/*}" || unresolved+=("$soname (needed by ${f#"$prefix"/})")
    else
      unresolved+=("$soname (needed by ${f#"$prefix"/})")
    fi
  done
done
[ ${#unresolved[@]} -eq 0 ] || die "libraries in no bundled package: ${unresolved[*]} (add the package, or to base if every machine has it)"

# The stubs, leaving out what the real libraries here and the C and C++ runtimes export.
find "$prefix/usr/lib" -type f -name 'lib*.so*' > "$work/real-libs.txt"
for f in /usr/lib/$arch/{libc.so.6,libm.so.6,libstdc++.so.6,libgcc_s.so.1}; do readlink -f "$f"; done >> "$work/real-libs.txt"
while read -r f; do
  readelf --dyn-syms -W "$f" 2>/dev/null | awk '$1 ~ /^[0-9]+:$/ && $7 != "UND" && $7 != "ABS" { sub(/@.*/, "", $8); print $8 }'
done < "$work/real-libs.txt" | sort -u > "$work/real-syms.txt"
for rel in "${!stubs[@]}"; do make_stub "${stubs[$rel]}" "$prefix/$rel" "$work/real-syms.txt"; done

# What update-alternatives sets up at install time (mpicc, mpirun, mpiexec -> the Open MPI ones,
# the MPI include folder, libblas.so.3 and liblapack.so.3): from each package's postinst, the
# highest priority where several offer the same link.
declare -A alt_to=() alt_prio=()
for p in "${!stage_of[@]}"; do
  pi=${stage_of[$p]}.control/postinst
  [ -f "$pi" ] || continue
  while read -r -a tok; do
    prio=0
    for ((i = 0; i < ${#tok[@]}; i++)); do
      case ${tok[i]} in
        --install) link=${tok[i+1]} target=${tok[i+3]} prio=${tok[i+4]} ;;
        --slave) link=${tok[i+1]} target=${tok[i+3]} ;;
        *) continue ;;
      esac
      [ -e "$prefix$target" ] || continue
      if [ -z "${alt_to[$link]:-}" ] || [ "$prio" -gt "${alt_prio[$link]}" ]; then
        alt_to[$link]=$target alt_prio[$link]=$prio
      fi
    done
  done < <(sed -e ':a' -e '/\\$/{N;s/\\\n//;ba' -e '}' "$pi" | grep -E '^\s*update-alternatives .*--install' | grep -v '\$')
done
for link in "${!alt_to[@]}"; do
  mkdir -p "$prefix$(dirname "$link")"
  ln -sfn "$(realpath -m -s --relative-to="$(dirname "$link")" "${alt_to[$link]}")" "$prefix$link"
done

# Links relative, so they resolve inside the prefix wherever it is unpacked; links into what was
# dropped go; then empty folders.
while read -r l; do
  t=$(readlink "$prefix/$l")
  if [[ $t == /* ]]; then
    ln -sfn "$(realpath -m -s --relative-to="/$(dirname "$l")" "/$(link_target "$l" "$prefix")")" "$prefix/$l"
  fi
done < <(cd "$prefix" && find . -type l -printf '%P\n')
find "$prefix" -xtype l -delete
find "$prefix" -type d -empty -delete

# HDF5's compiler wrappers name their prefix /usr; FindHDF5 links a test program with one and asks
# it for the paths, so they work their prefix out from where they are instead, look for the
# libraries HDF5 needs (-lcrypto -lcurl -lsz) there too, and link the shared HDF5 (the static one
# is not shipped).
for f in "$prefix"/usr/bin/h5*; do
  [ -f "$f" ] && [ ! -L "$f" ] && grep -q '^prefix="/usr"$' "$f" &&
    sed -i -e 's|^prefix="/usr"$|prefix="$(cd "$(dirname "$(readlink -f "$0")")/.." \&\& pwd)"|' \
           -e 's|^H5BLD_LDFLAGS=" *"$|H5BLD_LDFLAGS=" -L${libdir}"|' -e 's|^STATIC_AVAILABLE="yes"$|STATIC_AVAILABLE="no"|' "$f"
done
# (CMake's exports name their original folder only to compare it with where they are.)
if grep -rE '"/usr/(include|lib)' --include='*.cmake' "$prefix" | grep -vE '_realOrig|set\(_IMPORT_PREFIX "/usr' |
   cut -d: -f1 | sort -u > "$work/abs-paths.txt" && [ -s "$work/abs-paths.txt" ]; then
  log "note: CMake files that name /usr paths (check they do not matter): $(tr '\n' ' ' < "$work/abs-paths.txt")"
fi

# The runtime libraries by soname, for env.sh to link the ones the machine lacks into one folder.
# Open MPI's and PMIx's libraries always come from the bundle: they must match its plugins.
(cd "$prefix" && find usr/lib -type f -name 'lib*.so*' -printf '%P\n' | sort | while read -r f; do
  soname=$(readelf -d "usr/lib/$f" 2>/dev/null | sed -n 's/.*(SONAME).*\[\(.*\)\]/\1/p')
  [ -n "$soname" ] || continue
  case $f in
    */openmpi3/* | */pmix/*) continue ;; # plugins, opened by path
    */openmpi/* | */pmix2/* | */libmpi* | */libopen-* | */libmca_common_* | */libpmix*) kind=always ;;
    *) kind=if-absent ;;
  esac
  [ -n "${stubs[usr/lib/$f]:-}" ] && kind=$kind,stub
  echo "$soname usr/lib/$f $kind"
done) > "$prefix/sonames.txt"

cat > "$prefix/env.sh" <<'EOF'
# Source this (bash) to build against the gdlam dependency bundle from wherever it was unpacked
# (made by scripts/gpu_bundle.sh). GDLAM_BUNDLE_LIBS=all puts every bundled library ahead of the
# machine's, not only the ones the machine lacks (for a test of the bundle on a full machine).
GDLAM_PREFIX=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
export GDLAM_PREFIX
export PATH=$GDLAM_PREFIX/usr/bin:$PATH
export CMAKE_PREFIX_PATH=$GDLAM_PREFIX/usr${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}
# Open MPI finds its plugins, help texts and wrapper-compiler data under OPAL_PREFIX; PMIx has no
# such variable, so its plugin folder is named; Debian's settings (/etc/openmpi) come from here.
export OPAL_PREFIX=$GDLAM_PREFIX/usr
export PMIX_MCA_mca_base_component_path=$GDLAM_PREFIX/usr/lib/x86_64-linux-gnu/pmix2/lib/pmix
export OMPI_MCA_mca_base_param_files=$GDLAM_PREFIX/etc/openmpi/openmpi-mca-params.conf
# Runtime libraries: one folder of links to the bundle's, leaving out those the machine has itself
# (its own, newer builds serve every program on it; a bundled copy ahead of them would shadow them).
# The linker looks here too for the libraries that the bundled ones need.
_gdlam_ld=$GDLAM_PREFIX/ld
rm -rf "$_gdlam_ld" && mkdir -p "$_gdlam_ld"
declare -A _gdlam_sys=()
while read -r _s _; do _gdlam_sys[$_s]=1; done < <({ ldconfig -p || /sbin/ldconfig -p; } 2>/dev/null | awk '/x86-64/ { print $1 }')
while read -r _s _f _k; do
  if [ "${GDLAM_BUNDLE_LIBS:-}" = all ] || [[ $_k == always* ]] || [ -z "${_gdlam_sys[$_s]:-}" ]; then
    ln -sf "$GDLAM_PREFIX/$_f" "$_gdlam_ld/$_s"
  fi
done < "$GDLAM_PREFIX/sonames.txt"
unset _gdlam_sys _s _f _k
export LD_LIBRARY_PATH=$_gdlam_ld${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
unset _gdlam_ld
EOF

# --- 4. Pack --------------------------------------------------------------------------------------
log "packing $(du -sb "$prefix" | cut -f1 | awk '{ printf "%d", $1 / 1000000 }') MB ($(find "$prefix" -type f | wc -l) files, ${#stubs[@]} stubs) with xz -9"
tar -C "$prefix" --sort=name --owner=0 --group=0 --numeric-owner -cf - . | xz -9 -T2 > "$out/$archive.tmp"
mv "$out/$archive.tmp" "$out/$archive"
cp "$work/packages.txt" "$out/packages.txt"
echo "$key" > "$out/bundle.key"
report_size
