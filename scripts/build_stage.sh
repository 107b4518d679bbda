#!/usr/bin/env bash
# Developers: rebuild one compiled stage (native/<stage>.cpp) of the editable install in .venv
# quickly, without re-running pip: its own CMake build folder, then an atomic replace of the
# module that `pip install -e .` put in .venv (satbake.native.<stage>).
#   bash scripts/build_stage.sh resample [more stages...]
set -euo pipefail
cd "$(dirname "$0")/.."
py=.venv/bin/python
dest=$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["platlib"])')/satbake/native
mkdir -p "$dest"
for stage in "$@"; do
  dir=build/stage-$stage
  if [ ! -f "$dir/build.ninja" ]; then
    cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=Release -DSATBAKE_ONLY="$stage" \
      -DPython_EXECUTABLE="$PWD/$py" >/dev/null
  fi
  cmake --build "$dir"
  so=$(ls "$dir"/"$stage".*.so)
  cp "$so" "$dest/.$(basename "$so").new"
  mv -f "$dest/.$(basename "$so").new" "$dest/$(basename "$so")"
  cp "$dir/build_info.py" "$dest/build_info.py"
  echo "build_stage: $stage -> $dest/$(basename "$so")"
done
