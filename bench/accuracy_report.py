"""Produce the numbers of ``docs/accuracy.md``: ``satbake verify`` on the three shared probes.

For each probe in ``../shared/probes`` it bakes (CPU backend, ``wrap`` tables, default face size)

* ``default``: the defaults (GGX chain ``chain_method=auto``, irradiance ``brute``);
* ``paper``:   the paper's methods (``chain_method=paper``, ``diffuse_method=paper``);
* ``sh9+lights`` and ``sh9``: irradiance only, the two SH alternatives;

runs :func:`satbake.check.verify.verify` on each (``--samples`` texels per output, seed 0) and
writes ``bench/results/accuracy.json`` and a Markdown table ``bench/results/accuracy.md``
(pasted into ``docs/accuracy.md``).  Usage::

    PYTHONPATH=.:cli python bench/accuracy_report.py [--samples 512] [--probes DIR] [--out DIR]

About 2 minutes on a 2-core CPU with the defaults.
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

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": {"chain_method": "paper", "diffuse_method": "paper"},
    "sh9+lights": {"diffuse_method": "sh9+lights", "outputs": ("irradiance",)},
    "sh9": {"diffuse_method": "sh9", "outputs": ("irradiance",)},
}


def run(probes: list[Path], samples: int, work: Path) -> dict[str, Any]:
    from satbake.check.verify import verify
    from satbake.pipeline.flow import bake

    results: dict[str, Any] = {"samples": samples, "probes": {}}
    for probe in probes:
        entry: dict[str, Any] = {}
        for variant, overrides in VARIANTS.items():
            out = work / probe.stem / variant
            start = time.perf_counter()
            manifest = bake(probe, out, backend="cpu", **overrides)
            seconds = time.perf_counter() - start
            report = verify(out, samples=samples, seed=0, probe_path=probe)
            entry[variant] = {
                "bake_seconds": round(seconds, 2),
                "timings": manifest["timings"],
                "checks": report["checks"],
            }
            print(
                f"{probe.stem} {variant}: baked in {seconds:.1f} s, verified in "
                f"{report['seconds']:.1f} s",
                file=sys.stderr,
            )
        results["probes"][probe.stem] = entry
    return results


def markdown(results: dict[str, Any]) -> str:
    """Two tables: GGX chain mean error per level, and irradiance mean / max error."""
    lines = [
        f"Texels per output: {results['samples']} (seed 0). Relative error = "
        "|est - ref|_1 / |ref|_1 over RGB; energy = output / source integral.",
        "",
    ]
    for layout in ("dual-paraboloid", "cube"):
        lines += [
            f"**GGX chain, {layout}**: mean (max) relative error per level; energy ratio",
            "",
            "| probe | method | "
            + " | ".join(f"r={r:.1f}" for r in (0, 0.2, 0.4, 0.6, 0.8, 1))
            + " | energy (min..max) |",
            "|---|---|" + "---|" * 7,
        ]
        for probe, entry in results["probes"].items():
            for variant in ("default", "paper"):
                checks = [
                    c
                    for c in entry[variant]["checks"]
                    if c["role"] == "chain" and c["layout"] == layout
                ]
                cells = [f"{100 * c['mean']:.2f}% ({100 * c['max']:.1f}%)" for c in checks]
                energy = [c["energy_ratio"] for c in checks]
                lines.append(
                    f"| {probe} | {variant} | "
                    + " | ".join(cells)
                    + f" | {min(energy):.4f}..{max(energy):.4f} |"
                )
        lines.append("")
    lines += [
        "**Irradiance E/pi**: mean / p99 / max relative error, energy ratio",
        "",
        "| probe | method | layout | mean | p99 | max | energy |",
        "|---|---|---|---|---|---|---|",
    ]
    for probe, entry in results["probes"].items():
        for variant in VARIANTS:
            for c in entry[variant]["checks"]:
                if c["role"] != "irradiance":
                    continue
                lines.append(
                    f"| {probe} | {c['method']} | {c['layout']} | {100 * c['mean']:.3f}% | "
                    f"{100 * c['p99']:.3f}% | {100 * c['max']:.3f}% | "
                    f"{c['energy_ratio']:.4f} |"
                )
    lines += [
        "",
        "**Bake time** (default variant, this machine, CPU backend): "
        + ", ".join(
            f"{p} {e['default']['bake_seconds']:.1f} s" for p, e in results["probes"].items()
        ),
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=512)
    parser.add_argument("--probes", type=Path, default=ROOT.parent / "shared" / "probes")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = parser.parse_args()
    probes = sorted(args.probes.glob("*.exr"))
    if not probes:
        print(f"no probes in {args.probes}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as work:
        results = run(probes, args.samples, Path(work))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "accuracy.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "accuracy.md").write_text(markdown(results))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
