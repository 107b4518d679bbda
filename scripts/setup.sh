#!/usr/bin/env bash
# Set up everything satbake needs on a fresh machine, idempotently:
#   - system libraries for headless GL (Mesa llvmpipe over EGL) when missing (apt, as root);
#   - a virtual environment in .venv with satbake (editable) and its test tools.
# Re-running is cheap: the venv is rebuilt only when pyproject.toml changes.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${SATBAKE_VENV:-.venv}

# System packages: Mesa's EGL + llvmpipe for the gl backend, Debian's PoCL (CPU OpenCL, the
# maintained 3.1; docs/backends.md says why not the PyPI wheel) for the cl backend.
need_apt=()
ldconfig -p | grep -q libEGL_mesa.so.0 || need_apt+=(libegl1 libegl-mesa0 libgl1-mesa-dri)
[ -e /etc/OpenCL/vendors/pocl.icd ] || need_apt+=(pocl-opencl-icd ocl-icd-libopencl1)
command -v npm >/dev/null || need_apt+=(nodejs npm)   # runs the independent KTX2/DDS readers
# Shader validation (docs/runtime-shader.md): GLSL -> SPIR-V -> HLSL / MSL; GLVND's libOpenGL for
# the render tests' cube-map mip uploads.
command -v glslangValidator >/dev/null || need_apt+=(glslang-tools)
command -v spirv-cross >/dev/null || need_apt+=(spirv-cross)
ldconfig -p | grep -q libOpenGL.so.0 || need_apt+=(libopengl0)
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing ${need_apt[*]}" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "setup: warning: missing ${need_apt[*]} and not root: gl/cl backends may not start" >&2
  fi
fi

stamp="$VENV/.satbake-setup"
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -c1-16)
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: creating $VENV and installing satbake with its dependencies" >&2
  "$PYTHON" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -e ".[dev]"
  echo "$want" > "$stamp"
fi

# Independent readers for the engine-format tests (three.js's ktx-parse, Babylon.js's DDS importer):
# pinned by tests/readers/package-lock.json.
readers=tests/readers
if [ ! -f "$readers/node_modules/.satbake-lock" ] || \
   ! cmp -s "$readers/package-lock.json" "$readers/node_modules/.satbake-lock"; then
  echo "setup: installing the npm test readers" >&2
  (cd "$readers" && npm ci --no-audit --no-fund --silent)
  cp "$readers/package-lock.json" "$readers/node_modules/.satbake-lock"
fi
