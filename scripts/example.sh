#!/usr/bin/env bash
# The main job on the bundled example probe: set up, bake, say where the outputs are.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
out=${1:-out/example}
.venv/bin/satbake bake examples/probes/courtyard.exr -o "$out"
echo
echo "outputs: $out/courtyard/ (manifest.json lists every file)"
