"""Bake the bundled probe with the Python API and print what the manifest says was written.

Run: .venv/bin/python examples/01_bake_one_probe.py [OUT_DIR]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import satbake

HERE = Path(__file__).resolve().parent


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp()) / "courtyard"
    manifest = satbake.bake(HERE / "probes" / "courtyard.exr", out, face_size=128, orders=(1, 2, 3))
    print(f"baked {manifest['input']['path']} on {manifest['backend']['name']}")
    print(f"faces: N={manifest['face_size']} P={manifest['padding']} M={manifest['texels']}")
    for entry in manifest["files"]:
        extra = f" order {entry['order']} {entry['encoding']}" if entry["role"] == "sat" else ""
        part = f"[{entry['part']}]" if "part" in entry else ""
        print(f"  {entry['role']:<10} {entry['path']}{part}{extra}")
    assert (out / "manifest.json").exists()
    print(f"total {manifest['timings']['total']:.2f} s -> {out}")


if __name__ == "__main__":
    main()
