"""The bake of a USD stage whose materials need three chain levels against the full default
bake of the same probe, in the same run (issue #20): ``--scene`` through the stage's dome light.

    .venv/bin/python bench/usd_scene_skip.py [--face-size 256] [--repeat 3]

Writes bench/results/usd_scene_skip.{json,md}.  The stage: one dome light on the example probe,
one metal at roughness 0.3 (levels 0.2 and 0.4 of the default six) and one at 0.6 (0.6 only):
three levels, no irradiance or SH.  Both bakes use the CPU backend, one job, no cache.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as bc

from satbake.manifest import read_manifest
from satbake.pipeline.flow import bake
from satbake.pipeline.usd_scene import analyse_stage
from satbake.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "examples" / "probes" / "courtyard.exr"
RESULTS = ROOT / "bench" / "results"


def write_stage(folder: Path) -> Path:
    from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdShade  # usd-core: the usd extra

    path = folder / "shot.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    dome = UsdLux.DomeLight.Define(stage, "/Sky")
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(PROBE)))
    dome.CreateTextureFormatAttr("latlong")
    for name, roughness in (("Brushed", 0.3), ("Satin", 0.6)):
        material = UsdShade.Material.Define(stage, f"/Looks/{name}")
        shader = UsdShade.Shader.Define(stage, f"/Looks/{name}/Surface")
        shader.CreateIdAttr("UsdPreviewSurface")
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
        shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(1.0)
        material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--face-size", type=int, default=256)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="satbake-usd-bench-"))
    analysis = analyse_stage(write_stage(work))
    (dome,) = analysis.probes
    settings = Settings(face_size=args.face_size, backend="cpu").replace(**dome.settings_changes())
    needs = analysis.needs_for(dome)
    bake(dome.texture, work / "warm", settings=settings)  # kernels, BRDF LUT cache
    times: dict[str, list[float]] = {"full": [], "scene": []}
    for i in range(args.repeat):
        for kind in ("full", "scene"):
            start = time.perf_counter()
            bake(
                dome.texture,
                work / f"{kind}{i}",
                settings=settings,
                needs=needs if kind == "scene" else None,
            )
            times[kind].append(time.perf_counter() - start)
    lean = read_manifest(work / "scene0")
    full = read_manifest(work / "full0")
    best = {k: min(v) for k, v in times.items()}
    result = {
        "machine": bc.machine_info(),
        "face_size": args.face_size,
        "repeat": args.repeat,
        "full_levels": [e["roughness"] for e in full["prefilter"]["chain"]],
        "scene_levels": [e["roughness"] for e in lean["prefilter"]["chain"]],
        "scene_skipped": sorted(s["what"] for s in lean["skipped"]),
        "seconds": times,
        "best_seconds": best,
        "ratio_full_over_scene": round(best["full"] / best["scene"], 2),
    }
    shutil.rmtree(work, ignore_errors=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "usd_scene_skip.json").write_text(json.dumps(result, indent=2) + "\n")
    (RESULTS / "usd_scene_skip.md").write_text(
        f"# USD scene skipping (face size {args.face_size}, best of {args.repeat})\n\n"
        f"Machine: {bc.machine_line(result['machine'])}.\n\n"
        "| bake | chain levels | best s |\n|---|---|---|\n"
        f"| full default | {result['full_levels']} + irradiance + SH | {best['full']:.2f} |\n"
        f"| stage (2 metals) | {result['scene_levels']} | {best['scene']:.2f} |\n\n"
        f"Ratio full / stage: **{result['ratio_full_over_scene']}x**. Skipped: "
        f"{', '.join(result['scene_skipped'])}.\n"
    )
    ratio = result["ratio_full_over_scene"]
    print(f"full {best['full']:.2f} s, stage {best['scene']:.2f} s: ratio {ratio}")


if __name__ == "__main__":
    main()
