"""``satbake verify OUT_DIR``: brute-force check of a bake's chains and irradiance.

Re-reads the source probe named in ``OUT_DIR/manifest.json`` (with the bake's reading settings),
evaluates a seeded random sample of texels of every chain level and irradiance output by float64
brute force over the source's texels, and prints per output the mean, p99 and max relative
error and the energy ratio (``satbake.check.verify``).  Then it reads every output as a renderer
does, at ``--directions`` random directions (the same ``--seed``): dual-paraboloid files
bilinearly with the runtime shader's seam blend, cube files with seamless bilinear filtering,
against the ground truth at those directions (mean, p99, max; error floor 5 % of the output's
mean).  ``--json`` prints the report as JSON.  ``--goals`` exits 8 when a check misses issue
#16's goals at the random directions (GGX levels r > 0: 3 % mean, 10 % max; irradiance: 1 %
mean, 3 % max); ``--fail-above X`` exits 8 when any check's mean relative error at the texel
centres exceeds X (a fraction).
A source whose sha256 differs from the manifest's is refused with exit 3 (the figures would
compare the outputs with another image), unless ``--allow-changed-source``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from satbake.errors import EXIT_CODES_HELP, ExitCode, ProbeError, SettingsError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "verify",
        help="check a bake's outputs against brute force over the source probe",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR", help="a bake's output folder")
    p.add_argument(
        "--samples", type=int, default=256, metavar="N", help="texels per output (default 256)"
    )
    p.add_argument(
        "--directions",
        type=int,
        default=512,
        metavar="N",
        help="random directions read as a renderer reads (default 512; 0: none)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="random seed of the texels and directions (0)"
    )
    p.add_argument("--probe", type=Path, help="source probe (default: the manifest's input path)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--allow-changed-source",
        action="store_true",
        help="verify even when the source's sha256 differs from the manifest's",
    )
    p.add_argument(
        "--fail-above",
        type=float,
        metavar="X",
        help="exit 8 if a mean relative error at the texel centres exceeds X (e.g. 0.03)",
    )
    p.add_argument(
        "--goals",
        action="store_true",
        help="exit 8 if a check misses its goal at the random directions (issue #16)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from satbake.check.verify import format_report, verify  # loads numpy (see satbake_cli)

    if args.samples < 1:
        raise SettingsError(f"--samples must be >= 1, not {args.samples}")
    if args.directions < 0 or (args.goals and args.directions < 1):
        need = "--goals needs --directions >= 1" if args.goals else "--directions must be >= 0"
        raise SettingsError(f"{need}, not {args.directions}")
    manifest = args.out_dir / "manifest.json"
    if not manifest.is_file():
        raise ProbeError(args.out_dir, "no manifest.json here: not a satbake output folder")
    report = verify(
        args.out_dir,
        args.samples,
        args.seed,
        args.probe,
        args.allow_changed_source,
        directions=args.directions,
    )
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_report(report))
    if args.fail_above is not None and any(c["mean"] > args.fail_above for c in report["checks"]):
        return ExitCode.NOT_ACCURATE
    if args.goals and report["within_goals"] is False:
        return ExitCode.NOT_ACCURATE
    return ExitCode.OK
