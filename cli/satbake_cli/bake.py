"""``satbake bake PROBE... -o OUT``: bake each probe into ``OUT/<probe stem>/``.

A failing probe never stops the others; each failure is reported on stderr (and in the ``--json``
summary).  Exit code: 0 all baked, 3 every probe was bad input, 6 some failed, 4/5 as named.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from satbake_cli import exitcodes


def _csv_ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, not {text!r}") from None


def _csv(text: str) -> tuple[str, ...]:
    return tuple(x for x in text.split(",") if x)


def _bytes(text: str) -> int:
    units = {"k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}
    try:
        if text[-1].lower() in units:
            return int(float(text[:-1]) * units[text[-1].lower()])
        return int(text)
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(f"expected a size like 512M or 4G, not {text!r}") from None


def add_settings_arguments(p: argparse.ArgumentParser) -> None:
    """Flags that map one-to-one onto :class:`satbake.settings.Settings` fields."""
    from satbake.backends import BACKEND_NAMES
    from satbake.probe import PROJECTIONS
    from satbake.sat import ENCODINGS
    from satbake.settings import EXR_COMPRESSIONS

    read = p.add_argument_group("reading the probe")
    read.add_argument("--projection", choices=("auto", *PROJECTIONS), help="source projection")
    read.add_argument("--layer", help="EXR part name or channel prefix to read")
    read.add_argument("--rotate", type=float, metavar="DEG", help="rotate about +Y (degrees)")
    read.add_argument("--flip-x", action="store_true", default=None, help="mirror x")
    read.add_argument("--input-colorspace", help="OCIO colour space of the file (default: its metadata)")
    read.add_argument("--working-space", help="OCIO working space (default Linear Rec.709 (sRGB))")
    read.add_argument("--ocio-config", help="OCIO config (default ocio://default)")
    read.add_argument("--allow-ldr", action="store_true", default=None, help="accept 8/16-bit images")
    read.add_argument("--sanitize", action="store_true", default=None, help="replace NaN/Inf by 0")
    read.add_argument("--keep-negative", action="store_true", default=None, help="do not clamp < 0")
    read.add_argument("--max-memory", type=_bytes, metavar="SIZE", help="refuse larger probes (4G)")
    faces = p.add_argument_group("faces and tables")
    faces.add_argument("--face-size", type=int, metavar="N", help="texels across [-1, 1] (auto)")
    faces.add_argument("--padding", type=int, metavar="P", help="padding texels (from max width)")
    faces.add_argument("--supersample", type=int, metavar="K", help="K x K samples per texel")
    faces.add_argument("--orders", type=_csv_ints, metavar="1,2", help="SAT orders to build")
    faces.add_argument("--encoding", choices=ENCODINGS, help="SAT encoding (default wrap)")
    faces.add_argument("--max-width", type=int, metavar="W", help="widest kernel (N/8)")
    faces.add_argument("--backend", choices=BACKEND_NAMES, help="where tables are built (auto)")
    out = p.add_argument_group("outputs")
    out.add_argument("--outputs", type=_csv, metavar="faces,sat", help="what to write")
    out.add_argument("--exr-compression", choices=EXR_COMPRESSIONS, help="EXR compression (zip)")


def settings_from_args(args: argparse.Namespace) -> Any:
    """Settings from the flags that were given (the rest keep their defaults)."""
    import dataclasses

    from satbake.settings import Settings

    names = {f.name for f in dataclasses.fields(Settings)}
    given = {k: v for k, v in vars(args).items() if k in names and v is not None}
    return Settings.from_mapping(given)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "bake",
        help="bake probes into faces, SATs and a manifest",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=exitcodes.HELP,
    )
    p.add_argument("probes", nargs="+", type=Path, metavar="PROBE", help="probe files")
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    add_settings_arguments(p)
    p.set_defaults(run=run)


def _destinations(probes: list[Path], out: Path) -> list[Path]:
    """OUT/<stem>, with the parent folder's name added where two probes share a stem."""
    stems = [p.stem for p in probes]
    return [
        out / (p.stem if stems.count(p.stem) == 1 else f"{p.parent.name}_{p.stem}") for p in probes
    ]


def run(args: argparse.Namespace) -> int:
    from satbake.errors import SatbakeError
    from satbake.pipeline import bake

    settings = settings_from_args(args)
    results: list[dict[str, Any]] = []
    codes: list[int] = []
    progress = _Progress(len(args.probes), enabled=not args.quiet and sys.stderr.isatty())
    for probe, destination in zip(args.probes, _destinations(args.probes, args.out), strict=True):
        start = time.perf_counter()
        progress.start(probe)
        try:
            manifest = bake(probe, destination, settings=settings)
        except SatbakeError as exc:
            print(f"satbake: error: {exc}", file=sys.stderr)
            codes.append(exc.exit_code)
            results.append({"probe": str(probe), "ok": False, "error": str(exc),
                            "exit_code": exc.exit_code})
            continue
        finally:
            progress.advance()
        codes.append(exitcodes.OK)
        results.append({"probe": str(probe), "ok": True, "out": str(destination),
                        "manifest": str(destination / "manifest.json"),
                        "backend": manifest["backend"]["name"],
                        "seconds": round(time.perf_counter() - start, 3)})
        if not args.quiet and not args.json:
            print(f"{probe} -> {destination}/ ({manifest['backend']['name']}, "
                  f"{results[-1]['seconds']:.2f} s)")
    progress.stop()
    code = _overall(codes)
    if args.json:
        print(json.dumps({"exit_code": code, "results": results}, indent=2))
    return code


def _overall(codes: list[int]) -> int:
    failed = [c for c in codes if c != exitcodes.OK]
    if not failed:
        return exitcodes.OK
    if len(failed) < len(codes):
        return exitcodes.PARTIAL
    return failed[0] if len(set(failed)) == 1 else exitcodes.PARTIAL


class _Progress:
    """A rich progress bar on a terminal; silent otherwise."""

    def __init__(self, total: int, enabled: bool) -> None:
        self._bar: Any = None
        if enabled:
            from rich.progress import Progress

            self._bar = Progress(transient=True)
            self._task = self._bar.add_task("baking", total=total)
            self._bar.start()

    def start(self, probe: Path) -> None:
        if self._bar is not None:
            self._bar.update(self._task, description=f"baking {probe.name}")

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.advance(self._task)

    def stop(self) -> None:
        if self._bar is not None:
            self._bar.stop()
