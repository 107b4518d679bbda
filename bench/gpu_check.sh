#!/usr/bin/env bash
# bench/gpu_check.sh: the GPU check of the gl and cl backends on a fresh NVIDIA machine (H100):
# device listing, bench/sat_throughput.py at 1024/2048/4096, and tests/sat/test_backends.py, all
# written to $OUT (at most 8 files).  Budget: under 5 minutes; each step has its own timeout.
#
# 1. Prepare, once, on a machine with network access, in the repository root:
#        bash bench/gpu_check.sh --prepare
#    downloads the Python wheels the GPU image lacks into .whl/ (cp312, manylinux x86_64), builds
#    satbake's own cp312 wheel there (its compiled kernels; needs a python3.12 here, or
#    PY312=/path/to/python3.12), and the
#    GL/EGL loader packages into .gl/ (Debian amd64), and ignores both in .git/info/exclude.
# 2. Run on the GPU machine (device tool): command `bash bench/gpu_check.sh`, carry [".whl", ".gl"],
#    timeout_s 400 (GPU_CHECK_SIZES=256 bash bench/gpu_check.sh is a quick local smoke run).
#    The image's python3 (3.12, with numpy, pytest, hypothesis) is used; satbake comes from the
#    wheel in .whl/, ahead of the checkout on PYTHONPATH.
#
# What it does there: unpacks .gl/*.deb into / (libEGL, libGL, libglvnd), points glvnd at NVIDIA's
# EGL vendor file, installs .whl/*.whl into /tmp/site, registers NVIDIA's OpenCL ICD
# (libnvidia-opencl.so.1) in /etc/OpenCL/vendors, then runs the three steps.  Without that
# library the cl tests fail (by design: no silent skip); devices.txt then says why.
# Exit status: that of pytest.
set -uo pipefail
cd "$(dirname "$0")/.."

# ~1.5 MB of wheels (pocl-binary-distribution would be 58 MB, over the 64 MiB the tool carries:
# cl runs on NVIDIA's own OpenCL driver there).
WHEELS=(moderngl==5.13.0 glcontext==3.1.0 pyopencl==2026.1.5 pytools==2026.1.1
        platformdirs==4.14.10 siphash24==1.9)
DEBS=(libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)

if [ "${1:-}" = "--prepare" ]; then
  set -e
  grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo /.whl/ >> .git/info/exclude
  grep -qx '/.gl/' .git/info/exclude 2>/dev/null || echo /.gl/ >> .git/info/exclude
  mkdir -p .whl .gl /tmp/amd64/partial
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    --platform manylinux1_x86_64 -d .whl "${WHEELS[@]}"
  # satbake itself for the image's CPython 3.12: its compiled kernels, built with the locked
  # build tools (requirements/user.txt) by this machine's python3.12.
  build=$(mktemp -d)
  awk '/^(scikit-build-core|nanobind|cmake|ninja|packaging|pathspec)==/{keep=1} /^[a-z]/ && !/^(scikit-build-core|nanobind|cmake|ninja|packaging|pathspec)==/{keep=0} keep' \
    requirements/user.txt > "$build/build-tools.txt"
  "${PY312:-python3.12}" -m venv "$build/venv"
  "$build/venv/bin/pip" install -q --require-hashes --no-deps -r "$build/build-tools.txt"
  rm -f .whl/satbake-*.whl
  "$build/venv/bin/pip" wheel -q --no-deps --no-build-isolation -w .whl .
  rm -rf "$build"
  o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
  # shellcheck disable=SC2086
  apt-get $o update -qq && (cd .gl && apt-get $o download "${DEBS[@]}")
  ls -l .whl .gl
  exit 0
fi

OUT=${OUT:-$PWD/out/gpu_check}
mkdir -p "$OUT"
LOG="$OUT/gpu_check.log"
log() { echo "[gpu_check $(date +%T)] $*" | tee -a "$LOG" >&2; }
export PYTHONUNBUFFERED=1
PY=${PYTHON:-python3}

# -- GL: glvnd + EGL loaders, NVIDIA vendor library ---------------------------------------------
if compgen -G ".gl/*.deb" > /dev/null; then
  for f in .gl/*.deb; do dpkg -x "$f" /; done
  ldconfig
  log "unpacked $(ls .gl/*.deb | wc -l) GL/EGL packages"
fi
nv_egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
if [ -f "$nv_egl" ]; then export __EGL_VENDOR_LIBRARY_FILENAMES=$nv_egl; fi
nv_vk=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -f "$nv_vk" ]; then export VK_DRIVER_FILES=$nv_vk; fi

# -- Python packages ------------------------------------------------------------------------------
if compgen -G ".whl/*.whl" > /dev/null; then
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/site .whl/*.whl 2>&1 | tail -3 | tee -a "$LOG"
  export PYTHONPATH=/tmp/site:$PWD:$PWD/cli${PYTHONPATH:+:$PYTHONPATH}
  log "installed $(ls .whl/*.whl | wc -l) wheels into /tmp/site"
else
  export PYTHONPATH=$PWD:$PWD/cli${PYTHONPATH:+:$PYTHONPATH}
  log "no .whl/ folder: using the image's packages"
fi

# -- OpenCL: NVIDIA's ICD, if the driver ships it ---------------------------------------------------
nv_cl=$(ls /usr/local/nvidia/lib64/libnvidia-opencl.so.1 /usr/local/nvidia/lib/libnvidia-opencl.so.1 \
  /usr/lib/x86_64-linux-gnu/libnvidia-opencl.so.1 2>/dev/null | head -1)
if [ -n "$nv_cl" ] && [ ! -e /etc/OpenCL/vendors/nvidia.icd ]; then
  mkdir -p /etc/OpenCL/vendors && echo "$nv_cl" > /etc/OpenCL/vendors/nvidia.icd
fi
log "NVIDIA OpenCL ICD: ${nv_cl:-none found: $(ls /usr/local/nvidia/lib64 2>&1 | grep -ci opencl) opencl files in /usr/local/nvidia/lib64}"

# -- 1. device listing ------------------------------------------------------------------------------
{
  nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv 2>&1
  "$PY" - <<'EOF' 2>&1
import platform, numpy
from satbake.sat.backends import status
print(f"python {platform.python_version()} numpy {numpy.__version__} on {platform.platform()}")
for row in status():
    print(f"{row.name:4} {'ok' if row.available else 'NO'}  {row.device or row.reason}")
EOF
} > "$OUT/devices.txt"
cat "$OUT/devices.txt" | tee -a "$LOG" >&2

# -- 2. throughput benchmark (cpu-reference left out: it is the slow oracle) -------------------------
log "bench"
timeout 200 "$PY" bench/sat_throughput.py --sizes "${GPU_CHECK_SIZES:-1024,2048,4096}" \
  --backends cpu-fast,gl-scan,gl-rd,cl --repeats 5 --out "$OUT" \
  > "$OUT/bench.txt" 2>&1
log "bench exit $? (tail below)"
tail -5 "$OUT/bench.txt" | tee -a "$LOG" >&2

# -- 3. reproducibility tests -------------------------------------------------------------------------
log "pytest tests/sat/test_backends.py"
timeout 150 "$PY" -m pytest tests/sat/test_backends.py -q -p no:cacheprovider \
  --junitxml="$OUT/junit.xml" > "$OUT/pytest.txt" 2>&1
rc=$?
tail -15 "$OUT/pytest.txt" | tee -a "$LOG" >&2
log "pytest exit $rc"
exit $rc
