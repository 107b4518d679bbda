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
# A read-only install, as in a shared image or a cluster's software tree: satbake must run from
# it and write nothing inside it (bench/first_run.py measures the same with empty caches).
package=$(ls -d "$work"/venv/lib/python*/site-packages/satbake)
chmod -R a-w "$package"
trap 'chmod -R u+w "$work"; rm -rf "$work"' EXIT
find "$package" | sort > "$work/before.txt"
probe="$OLDPWD/examples/probes/courtyard.exr"
for backend in gl cl; do  # each backend compiles its kernels from the wheel's satbake/_src
  "$work/venv/bin/satbake" bake "$probe" -o "$work/out-$backend" --face-size 64 --orders 1,2,3 \
    --backend "$backend" --no-cache -q
  grep -q "\"name\": \"$backend\"" "$work/out-$backend/courtyard/manifest.json"
  echo "wheel: bake on the $backend backend from the installed wheel OK"
done
"$work/venv/bin/satbake" bake "$probe" -o "$work/out-default" --no-cache -q  # default settings
find "$package" | sort > "$work/after.txt"
if ! cmp -s "$work/before.txt" "$work/after.txt"; then
  echo "wheel: the bakes wrote into the read-only install:" >&2
  diff "$work/before.txt" "$work/after.txt" >&2 || true
  exit 1
fi
echo "wheel: baked from a read-only install, nothing written inside it"
