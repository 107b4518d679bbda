"""``satbake verify OUT_DIR``: brute-force check of a bake's chains and irradiance.

Re-reads the source probe named in ``OUT_DIR/manifest.json`` (with the bake's reading settings),
evaluates a seeded random sample of texels of every chain level and irradiance output by float64
brute force over the source's texels, and prints per output the mean, p99 and max relative
error and the energy ratio (``satbake.check.verify``).  ``--json`` prints the report as JSON.
``--fail-above X`` exits 1 when any check's mean relative error exceeds X (a fraction).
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
    p.add_argument("--seed", type=int, default=0, help="random seed of the texel sample (0)")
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
        help="exit 1 if a mean relative error exceeds X (e.g. 0.03)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from satbake.check.verify import format_report, verify  # loads numpy (see satbake_cli)

    if args.samples < 1:
        raise SettingsError(f"--samples must be >= 1, not {args.samples}")
    manifest = args.out_dir / "manifest.json"
    if not manifest.is_file():
        raise ProbeError(args.out_dir, "no manifest.json here: not a satbake output folder")
    report = verify(args.out_dir, args.samples, args.seed, args.probe, args.allow_changed_source)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_report(report))
    if args.fail_above is not None and any(c["mean"] > args.fail_above for c in report["checks"]):
        return ExitCode.INTERNAL
    return ExitCode.OK
