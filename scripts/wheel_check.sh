#!/usr/bin/env bash
# Build the wheel, install it (not editable) into a fresh venv, and bake one probe with it from
# outside the checkout, so only what the wheel ships can be used.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# --no-isolation: the locked build tools of .venv, not whatever the index serves today
.venv/bin/python -m build -q --wheel --no-isolation --outdir "$work/dist" . >/dev/null
wheel=$(ls "$work"/dist/satbake-*.whl)
# Reuse the dependencies already in .venv through a .pth path entry (a plain path: .pth files
# there, such as the editable hook of the checkout, are not processed), and take satbake itself
# only from the wheel.
"${PYTHON:-python3}" -m venv "$work/venv"
site=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$site" > "$(ls -d "$work"/venv/lib/python*/site-packages)/satbake-deps.pth"
"$work/venv/bin/python" -m pip install -q --no-deps --no-index "$wheel"
cd "$work"
"$work/venv/bin/python" - <<'PY'
import satbake, satbake_cli, pathlib
path = pathlib.Path(satbake.__file__).resolve()
assert "site-packages" in str(path) and ".venv" not in str(path), f"satbake imported from {path}"
print("wheel: satbake from", path.parent)
PY
probe="$OLDPWD/examples/probes/courtyard.exr"
for backend in gl cl; do  # each backend compiles its kernels from the wheel's satbake/_src
  "$work/venv/bin/satbake" bake "$probe" -o "$work/out-$backend" --face-size 64 --orders 1,2,3 \
    --backend "$backend" --no-cache -q
  grep -q "\"name\": \"$backend\"" "$work/out-$backend/courtyard/manifest.json"
  echo "wheel: bake on the $backend backend from the installed wheel OK"
done
