#!/usr/bin/env bash
# An asset-pipeline step: bake probes, read the JSON summary, fail the step on any error.
# Run: bash examples/04_pipeline_hook.sh [OUT_DIR]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
satbake=${SATBAKE:-$here/../.venv/bin/satbake}
out=${1:-$(mktemp -d)}
mkdir -p "$out"
set +e
"$satbake" bake "$here/probes/courtyard.exr" -o "$out" --face-size 64 --json -q > "$out/summary.json"
code=$?
set -e
python3 - "$out/summary.json" <<'PY'
import json, sys
summary = json.load(open(sys.argv[1]))
for r in summary["results"]:
    print(("baked  " if r["ok"] else "FAILED ") + r["probe"] + "  " + r.get("manifest", r.get("error", "")))
PY
echo "satbake exit code: $code"
exit "$code"
