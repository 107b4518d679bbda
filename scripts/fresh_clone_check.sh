#!/usr/bin/env bash
# The README's example command on a fresh clone of this checkout's HEAD, into a fresh venv from
# the lock (pip's download cache may be reused): what a new user runs first. scripts/test.sh
# (so CI) runs it last; CI itself is the README's test command on a fresh clone.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
git clone -q --no-hardlinks "$PWD" "$work/clone"
cd "$work/clone"
start=$(date +%s)
SATBAKE_VENV="$work/venv" bash scripts/example.sh "$work/out" >"$work/example.log" 2>&1 ||
  { cat "$work/example.log"; echo "fresh clone: scripts/example.sh failed" >&2; exit 1; }
manifest="$work/out/courtyard/manifest.json"
[ -s "$manifest" ] || { echo "fresh clone: no $manifest" >&2; exit 1; }
# The users' install holds satbake and its runtime packages only: no developer tool.
for tool in pytest mypy ruff hypothesis; do
  if "$work/venv/bin/python" -c "import $tool" 2>/dev/null; then
    echo "fresh clone: the users' install has the developers' $tool" >&2
    exit 1
  fi
done
echo "fresh clone: scripts/example.sh set up a fresh venv from the lock and baked" \
  "courtyard in $(( $(date +%s) - start )) s; no developer tools installed"
