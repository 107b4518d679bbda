#!/usr/bin/env bash
# Set up satbake in a virtual environment (.venv, or $SATBAKE_VENV), idempotently, from the lock:
#   bash scripts/setup.sh          the users' install: satbake and its runtime dependencies
#   bash scripts/setup.sh --dev    the developers' install: an editable satbake, the test tools,
#                                  the system packages of requirements/apt.txt, the npm readers
#   bash scripts/setup.sh --cluster  the users' install plus Dask distributed (satbake[cluster],
#                                  requirements/cluster.txt): satbake bake --cluster
#   bash scripts/setup.sh --usd    the users' install plus Pixar's usd-core (satbake[usd],
#                                  requirements/usd.txt): satbake bake --scene stage.usd
# Every Python package comes from requirements/{user,dev,cluster,usd}.txt with its hash (pip --require-hashes),
# so a newer release of any of them changes nothing until `bash scripts/lock.sh` is committed.
# Building satbake's compiled kernels needs a C++17 compiler (g++ or clang++); everything else
# the build uses (CMake, Ninja, scikit-build-core, nanobind) comes from the lock.
# Re-running is cheap: the venv is rebuilt only when the lock, the sources or this file change.
set -euo pipefail
cd "$(dirname "$0")/.."

mode=user
[ "${1:-}" = "--dev" ] && mode=dev
[ "${1:-}" = "--cluster" ] && mode=cluster
[ "${1:-}" = "--usd" ] && mode=usd
PYTHON=${PYTHON:-python3}
VENV=${SATBAKE_VENV:-.venv}
say() { echo "setup: $*" >&2; }

apt_install() {  # apt_install PACKAGE... (as root; otherwise say what is missing and stop)
  if [ "$(id -u)" != 0 ]; then
    say "missing system packages: $*; install them (apt-get install $*) and run this again"
    exit 1
  fi
  say "installing $*"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

command -v c++ >/dev/null || command -v g++ >/dev/null || apt_install g++

if [ "$mode" = dev ]; then
  # System packages for the gl / cl backends' tests and the shader validation, checked against
  # the versions the tests were written for (requirements/apt.txt).
  missing=()
  while read -r package _; do
    dpkg-query -W -f '${Status}' "$package" 2>/dev/null | grep -q "install ok installed" ||
      missing+=("$package")
  done < <(grep -v '^#' requirements/apt.txt)
  [ ${#missing[@]} -eq 0 ] || apt_install "${missing[@]}"
  while read -r package tested _; do
    have=$(dpkg-query -W -f '${Version}' "$package")
    if ! dpkg --compare-versions "$have" ge "$tested"; then
      say "$package $have is older than $tested, the version the tests were written against"
      exit 1
    fi
  done < <(grep -v '^#' requirements/apt.txt)
  command -v npm >/dev/null || apt_install nodejs npm  # the independent KTX2 / DDS readers
  node_major=$(node -p 'process.versions.node.split(".")[0]')
  [ "$node_major" -ge 18 ] || { say "Node.js $node_major is older than 18 (tests/readers)"; exit 1; }
fi

lock=requirements/$mode.txt
stamp="$VENV/.satbake-setup"
fingerprint() {  # fingerprint MODE: what a venv set up in MODE was made from
  (echo "$1"; cat "requirements/$1.txt" pyproject.toml CMakeLists.txt scripts/setup.sh native/*) |
    sha256sum | cut -c1-16
}
want=$(fingerprint "$mode")
have=$(cat "$stamp" 2>/dev/null || true)
# A current developers' venv holds everything the users' (and the cluster, usd) install does: keep it.
[ "$mode" != dev ] && [ "$have" = "$(fingerprint dev)" ] && want=$have
if [ ! -x "$VENV/bin/python" ] || [ "$have" != "$want" ]; then
  [ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
  say "installing the locked packages of $lock into $VENV"
  "$VENV/bin/python" -m pip install -q --require-hashes --no-deps -r "$lock"
  # pip-sync's job without pip-tools: remove what the lock does not name (a stale venv).
  "$VENV/bin/python" - "$lock" <<'PY'
import re, subprocess, sys
from importlib import metadata
want = {re.sub(r"[-_.]+", "-", line.split("==")[0]).lower()
        for line in open(sys.argv[1]) if "==" in line and not line.startswith((" ", "#"))}
have = {re.sub(r"[-_.]+", "-", d.metadata["Name"]).lower() for d in metadata.distributions()}
extra = sorted(have - want - {"satbake", "setuptools"})
if extra:
    subprocess.run([sys.executable, "-m", "pip", "uninstall", "-q", "-y", *extra], check=True)
PY
  say "building satbake (compiled kernels: about a minute)"
  editable=()
  [ "$mode" = dev ] && editable=(-e)
  "$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation "${editable[@]}" .
  echo "$want" > "$stamp"
fi

if [ "$mode" = dev ]; then
  # Independent readers for the engine-format tests (three.js's ktx-parse, Babylon.js's DDS
  # importer), locked by tests/readers/package-lock.json.
  readers=tests/readers
  if [ ! -f "$readers/node_modules/.satbake-lock" ] ||
     ! cmp -s "$readers/package-lock.json" "$readers/node_modules/.satbake-lock"; then
    say "installing the npm test readers"
    (cd "$readers" && npm ci --no-audit --no-fund --silent)
    cp "$readers/package-lock.json" "$readers/node_modules/.satbake-lock"
  fi
fi
