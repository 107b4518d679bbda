#!/usr/bin/env bash
# Re-resolve the lock files in requirements/ (a deliberate commit that must pass CI):
#   bash scripts/lock.sh              newest versions within pyproject.toml's ranges
#   bash scripts/lock.sh --keep       only what changed in pyproject.toml / requirements/*.in
# user.txt: satbake's runtime dependencies and its build tools (what scripts/example.sh installs);
# dev.txt: user.txt's versions plus the developers' tools (what scripts/test.sh installs);
# cluster.txt: user.txt's versions plus Dask distributed at dev.txt's versions (the cluster extra,
# what scripts/setup.sh --cluster installs: docs/distributed.md);
# usd.txt: user.txt's versions plus Pixar's usd-core at dev.txt's version (the usd extra, what
# scripts/setup.sh --usd installs: satbake bake --scene stage.usd, docs/pipeline.md).
# All four pin every package with its hashes; pip installs them with --require-hashes.
set -euo pipefail
cd "$(dirname "$0")/.."
upgrade=--upgrade
[ "${1:-}" = "--keep" ] && upgrade=
tools=$(mktemp -d)
trap 'rm -rf "$tools"' EXIT
python3 -m venv "$tools/venv"
"$tools/venv/bin/pip" install -q pip-tools==7.6.2
compile=("$tools/venv/bin/pip-compile" -q $upgrade --generate-hashes --allow-unsafe --strip-extras
  --no-emit-index-url --no-emit-trusted-host --no-emit-find-links --resolver=backtracking
)
export CUSTOM_COMPILE_COMMAND="bash scripts/lock.sh"
"${compile[@]}" -o requirements/user.txt pyproject.toml requirements/build.in
"${compile[@]}" --extra dev -o requirements/dev.txt pyproject.toml requirements/build.in \
  requirements/dev.in
"${compile[@]}" --extra cluster -o requirements/cluster.txt pyproject.toml requirements/build.in \
  requirements/cluster.in
"${compile[@]}" --extra usd -o requirements/usd.txt pyproject.toml requirements/build.in \
  requirements/usd.in
echo "lock: requirements/user.txt ($(grep -c '==' requirements/user.txt) packages)," \
  "requirements/dev.txt ($(grep -c '==' requirements/dev.txt) packages)," \
  "requirements/cluster.txt ($(grep -c '==' requirements/cluster.txt) packages)," \
  "requirements/usd.txt ($(grep -c '==' requirements/usd.txt) packages)"
