"""Golden outputs: what every bake of the shared probes writes, byte for byte.

A restructuring must not change a single output byte.  :data:`CASES` bakes the three shared
probes with the CPU backend (default settings, a rotated, mirrored order 1-3 variant, cube-only
and dual-paraboloid-only chains, the paper method; see the comments); every
file's sha256 is kept in ``tests/golden_outputs.json``.  The manifest is compared after dropping
what describes the run rather than the result (timings, the CPU's name, the user's cache folder,
the input's folder, the package version).

After a deliberate change of the outputs, regenerate and commit the new hashes (the diff names
the files that changed)::

    .venv/bin/python -m tests.helpers.golden_outputs --update

The hashes hold for the locked tool chain on the CI image; a libm or compiler change that moves
the last bit of a float is such a deliberate change too.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from tests.helpers.paths import ROOT, SHARED_PROBES

GOLDEN = ROOT / "tests" / "golden_outputs.json"
PROBES = ("bpy_world_courtyard", "bpy_world_sunrise", "pmndrs_warehouse")
CASES: dict[str, list[str]] = {
    "default": [],
    "rotated-orders-1-3": ["--rotate", "37", "--flip-x", "--orders", "1,2,3", "--face-size", "128"],
    # a cube-only chain: smaller working faces, the KTX2 streamed while the levels are computed
    "cube-only-chain": ["--outputs", "chain,irradiance", "--chain-layouts", "cube", "--levels", "9",
                        "--face-size", "512", "--format", "exr,ktx2,dds"],
    # a dual-paraboloid-only chain: engine files and previews resampled from the paraboloids
    "dp-only-chain": ["--outputs", "chain,preview,irradiance,sh", "--chain-layouts",
                      "dual-paraboloid", "--format", "exr,ktx2", "--face-size", "128",
                      "--preview-format", "exr"],
    # the paper's method and encoding, an explicit roughness list, float texels
    "paper-roughness": ["--outputs", "sat,chain,shader", "--roughness", "0,0.3,0.7,1",
                        "--chain-method", "paper", "--encoding", "paper", "--face-size", "128",
                        "--pixel-type", "float"],
}  # fmt: skip
RUN_KEYS = {"timings", "seconds", "device", "cache", "cached", "satbake_version"}


def _normalised(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _normalised(v) for k, v in value.items() if k not in RUN_KEYS}
    if isinstance(value, list):
        return [_normalised(v) for v in value]
    return value


def manifest_digest(path: Path) -> str:
    manifest = json.loads(path.read_text())
    manifest["input"]["path"] = Path(manifest["input"]["path"]).name
    text = json.dumps(_normalised(manifest), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def digests(folder: Path) -> dict[str, str]:
    """sha256 of every file under a bake's folder (the manifest normalised)."""
    out = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        name = path.relative_to(folder).as_posix()
        if name == "manifest.json":
            out[name] = manifest_digest(path)
        else:
            out[name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def bake_case(case: str, out: Path) -> dict[str, dict[str, str]]:
    """Bake the shared probes for one case with the installed CLI; {probe: {file: sha256}}."""
    exe = Path(sys.executable).with_name("satbake")
    probes = [str(SHARED_PROBES / f"{name}.exr") for name in PROBES]
    run = subprocess.run(
        [str(exe), "bake", *probes, "-o", str(out), "--no-config", "--no-cache",
         "--backend", "cpu", "--jobs", "1", *CASES[case]],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    if run.returncode != 0:
        raise RuntimeError(f"bake failed ({run.returncode}): {run.stderr}")
    return {name: digests(out / name) for name in PROBES}


def _flat(table: dict[str, dict[str, dict[str, str]]]) -> dict[str, str]:
    """{"case/probe/file": sha256}."""
    return {
        f"{case}/{probe}/{name}": digest
        for case, probes in table.items()
        for probe, files in probes.items()
        for name, digest in files.items()
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", action="store_true", help=f"rewrite {GOLDEN.name}")
    args = parser.parse_args()
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case in CASES:
            result[case] = bake_case(case, Path(tmp) / case)
    if args.update:
        GOLDEN.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN}")
        return 0
    golden = json.loads(GOLDEN.read_text())
    flat_golden = _flat(golden)
    flat_result = _flat(result)
    changed = sorted(k for k in flat_golden.keys() | flat_result.keys()
                     if flat_golden.get(k) != flat_result.get(k))  # fmt: skip
    print("\n".join(changed) or "identical")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
