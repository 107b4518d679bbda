"""Issue #16's baseline: ``satbake verify`` at random directions on the hard and shared probes.

Bakes, at default settings (CPU backend), each hard probe of ``tests/helpers/hard_probes.py``
(256 x 128 equirect, written here) and each shared probe in ``../shared/probes``, then runs
:func:`satbake.check.verify.verify` on each: ``--samples`` texel centres and ``--directions``
random directions per output (seed 0), the outputs read as a renderer reads them (bilinear with
the shader's seam blend, seamless cube filtering).  Writes ``bench/results/direction_accuracy.json``
(every check) and ``bench/results/direction_accuracy.md`` (the tables of docs/accuracy.md).
Usage::

    PYTHONPATH=.:cli python bench/direction_accuracy.py [--directions 512] [--samples 512]

About 1 minute on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "cli")]

LEVELS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)


def run(probes: dict[str, Path], samples: int, directions: int, work: Path) -> dict[str, Any]:
    from satbake.check.verify import verify
    from satbake.pipeline.flow import bake

    results: dict[str, Any] = {"samples": samples, "directions": directions, "probes": {}}
    for name, probe in probes.items():
        out = work / name
        start = time.perf_counter()
        manifest = bake(probe, out, backend="cpu")
        seconds = time.perf_counter() - start
        report = verify(out, samples=samples, seed=0, probe_path=probe, directions=directions)
        results["probes"][name] = {
            "face_size": manifest["face_size"],
            "bake_seconds": round(seconds, 2),
            "verify_seconds": report["seconds"],
            "within_goals": report["within_goals"],
            "checks": report["checks"],
        }
        print(
            f"{name}: baked in {seconds:.1f} s, verified in {report['seconds']:.1f} s",
            file=sys.stderr,
        )
    return results


def _cell(check: dict[str, Any] | None) -> str:
    if check is None:
        return "-"
    mark = "" if check["within_goals"] in (None, True) else " **x**"
    return f"{100 * check['dir_mean']:.2f} / {100 * check['dir_max']:.1f}{mark}"


def markdown(results: dict[str, Any]) -> str:
    """Per layout: mean / max % at the random directions per level and for the irradiance,
    then the texel-centre figures of the same checks beside them (irradiance and r = 1)."""
    lines = [
        f"Random directions per output: {results['directions']} (seed 0), uniform on the sphere; "
        "cell = mean / max relative error in % with the 5 % floor; **x** = above the goal "
        "(GGX r > 0: 3 / 10, irradiance: 1 / 3).",
        "",
    ]
    for layout in ("dual-paraboloid", "cube"):
        lines += [
            f"**{layout}**",
            "",
            "| probe | N | "
            + " | ".join(f"r={r:.1f}" for r in LEVELS)
            + " | irradiance | texel centres: r=1.0, irradiance (mean / max) |",
            "|---|---|" + "---|" * (len(LEVELS) + 2),
        ]
        for name, entry in results["probes"].items():
            checks = [c for c in entry["checks"] if c["layout"] == layout]
            by_level = {round(c["roughness"], 3): c for c in checks if c["role"] == "chain"}
            irr = next((c for c in checks if c["role"] == "irradiance"), None)
            top = by_level.get(1.0)
            centres = " ; ".join(
                f"{100 * c['mean']:.2f} / {100 * c['max']:.1f}" for c in (top, irr) if c
            )
            lines.append(
                f"| {name} | {entry['face_size']} | "
                + " | ".join(_cell(by_level.get(r)) for r in LEVELS)
                + f" | {_cell(irr)} | {centres} |"
            )
        lines.append("")
    timing = ", ".join(
        f"{n} {e['bake_seconds']:.1f} + {e['verify_seconds']:.1f} s"
        for n, e in results["probes"].items()
    )
    lines.append(f"Bake + verify time (this machine, CPU backend): {timing}")
    return "\n".join(lines) + "\n"


def main() -> None:
    from tests.helpers.hard_probes import write_hard_probes

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=512)
    parser.add_argument("--directions", type=int, default=512)
    parser.add_argument("--probes", type=Path, default=ROOT.parent / "shared" / "probes")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        probes = {f"hard/{n}": p for n, p in write_hard_probes(work / "probes").items()}
        probes.update({p.stem: p for p in sorted(args.probes.glob("*.exr"))})
        results = run(probes, args.samples, args.directions, work / "out")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "direction_accuracy.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "direction_accuracy.md").write_text(markdown(results))
    print(markdown(results))


if __name__ == "__main__":
    main()
