"""``satbake info PROBE``: format, projection, size, colour space, dynamic range, bad values."""

from __future__ import annotations

import argparse
import json

from satbake.errors import ExitCode


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("info", help="describe a probe file", description=__doc__)
    p.add_argument("probe", help="probe file")
    p.add_argument("--projection", default="auto", help="projection (default: detect)")
    p.add_argument("--layer", help="EXR part or channel prefix to read")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from satbake.source.probe import inspect_probe  # loads numpy (see satbake_cli)

    info = inspect_probe(args.probe, args.projection, layer=args.layer)
    if args.json:
        print(json.dumps(info, indent=2, sort_keys=True, default=str))
    else:
        width = max(len(k) for k in info)
        for key, value in info.items():
            print(f"{key:<{width}}  {value}")
    return ExitCode.OK
