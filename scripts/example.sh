#!/usr/bin/env bash
# The main job on the bundled example probe: the users' install (scripts/setup.sh), a bake, and
# where the outputs are. scripts/example.sh [OUT] (default out/example).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
venv=${SATBAKE_VENV:-.venv}
out=${1:-out/example}
"$venv/bin/satbake" bake examples/probes/courtyard.exr -o "$out"
echo
echo "outputs: $out/courtyard/ (manifest.json lists every file)"
