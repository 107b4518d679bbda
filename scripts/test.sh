#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run calls exactly this):
#   setup, lint + format check + type check, pytest (GL on Mesa llvmpipe/EGL, OpenCL on PoCL:
#   both must start, none is skipped), then the wheel: build it, install it into a fresh venv,
#   and bake one probe from it (proves the packaged gl/ and cl/ sources ship); last, the README's
#   example command on a fresh clone, into a fresh venv from the lock.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --dev
py=.venv/bin/python

echo "== ruff"
.venv/bin/ruff check satbake cli tests bench examples
.venv/bin/ruff format --check satbake cli tests bench examples
echo "== mypy"
.venv/bin/mypy
echo "== pytest"
$py -m pytest -q ${PYTEST_ARGS:-}
echo "== wheel"
bash scripts/wheel_check.sh
echo "== fresh clone"
bash scripts/fresh_clone_check.sh
