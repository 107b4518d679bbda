#!/usr/bin/env bash
# Set up everything satbake needs on a fresh machine, idempotently:
#   - system libraries for headless GL (Mesa llvmpipe over EGL) when missing (apt, as root);
#   - a virtual environment in .venv with satbake (editable) and its test tools.
# Re-running is cheap: the venv is rebuilt only when pyproject.toml changes.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${SATBAKE_VENV:-.venv}

need_apt=()
for lib in libEGL.so.1 libEGL_mesa.so.0; do
  ldconfig -p | grep -q "$lib" || need_apt+=(libegl1 libegl-mesa0 libgl1-mesa-dri)
done
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing Mesa EGL (${need_apt[*]})" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "setup: warning: Mesa EGL missing and not root; the gl backend will be unavailable" >&2
  fi
fi

stamp="$VENV/.satbake-setup"
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -c1-16)
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: creating $VENV and installing satbake with its dependencies" >&2
  "$PYTHON" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -e ".[dev,pocl]"
  echo "$want" > "$stamp"
fi
