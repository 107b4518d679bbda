"""``satbake info PROBE``: format, projection, size, colour space, dynamic range, bad values.

``satbake info --scene FILE`` prints a scene's analysis instead, without baking: what its
materials need and, for a USD stage (``--variant SET=VALUE``), the dome lights' probes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from satbake.errors import ExitCode


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("info", help="describe a probe file", description=__doc__)
    p.add_argument("probe", nargs="?", help="probe file")
    p.add_argument("--projection", default="auto", help="projection (default: detect)")
    p.add_argument("--layer", help="EXR part or channel prefix to read")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument(
        "--scene", type=Path, metavar="FILE", help="describe a .gltf/.glb/.usd* scene instead"
    )
    p.add_argument(
        "--variant", action="append", default=[], metavar="SET=VALUE", help="USD variant"
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from satbake.errors import SettingsError
    from satbake.source.probe import inspect_probe  # loads numpy (see satbake_cli)

    if args.scene is not None:
        return _scene(args)
    if args.probe is None:
        raise SettingsError("info needs a PROBE or --scene FILE")
    info = inspect_probe(args.probe, args.projection, layer=args.layer)
    if args.json:
        print(json.dumps(info, indent=2, sort_keys=True, default=str))
    else:
        width = max(len(k) for k in info)
        for key, value in info.items():
            print(f"{key:<{width}}  {value}")
    return ExitCode.OK


def _scene(args: argparse.Namespace) -> int:
    from satbake.pipeline.scene import analyse_scene
    from satbake_cli.bake import _is_usd, stage_from_args

    if _is_usd(args.scene):
        info = stage_from_args(args).summary()
    else:
        info = analyse_scene(args.scene).summary()
    if args.json:
        print(json.dumps(info, indent=2, default=str))
    else:
        for key, value in info.items():
            items = value if isinstance(value, list) else [value]
            print(f"{key}:" if isinstance(value, list) else f"{key}: {value}")
            if isinstance(value, list):
                for item in items:
                    print(f"  {item}")
    return ExitCode.OK
