"""``satbake doctor``: library versions and each backend: its device, or why it cannot start."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
from typing import Any

from satbake._version import __version__
from satbake.errors import ExitCode, SatbakeError

LIBRARIES = ("numpy", "OpenImageIO", "PyOpenColorIO", "OpenEXR", "moderngl", "pyopencl")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("doctor", help="check libraries and backends", description=__doc__)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(run=run)


def _version(name: str) -> str:
    try:
        module = importlib.import_module(name)
    except Exception as exc:  # a broken install is exactly what doctor reports
        return f"missing ({exc.__class__.__name__}: {exc})"
    return str(getattr(module, "__version__", getattr(module, "VERSION", "installed")))


def _kernels() -> dict[str, Any]:
    """The compiled CPU kernels: the ISA level and compiler of the build, and whether they load
    on this CPU."""
    try:  # imported here: a broken install (no compiled kernels) is what doctor reports
        from satbake import native
        from satbake.native import build_info

        native.load("texels")
    except Exception as exc:  # a broken install or an older CPU is what doctor reports
        return {"ok": False, "reason": f"{exc.__class__.__name__}: {exc}"}
    return {
        "ok": True,
        "isa": build_info.ISA or "compiler default",
        "compiler": build_info.COMPILER,
        "threads": native.get_threads(),
    }


def run(args: argparse.Namespace) -> int:
    from satbake.sat import backends  # loads numpy (see satbake_cli)

    rows = backends.status()
    auto: dict[str, Any]
    try:
        chosen, passed_over = backends.resolve_explained("auto")
        auto = {"name": chosen.name, "passed_over": passed_over}
        chosen.close()
    except SatbakeError as exc:
        auto = {"name": None, "passed_over": [str(exc)]}
    report: dict[str, Any] = {
        "satbake": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "libraries": {name: _version(name) for name in LIBRARIES},
        "kernels": _kernels(),
        "backends": [row.__dict__ for row in rows],
        "auto": auto,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"satbake {__version__} on Python {report['python']} ({report['platform']})")
        for name, version in report["libraries"].items():
            print(f"  {name:<14} {version}")
        kernels = report["kernels"]
        if kernels["ok"]:
            print(
                f"compiled kernels: {kernels['isa']}, {kernels['compiler']}, "
                f"{kernels['threads']} threads"
            )
        else:
            print(f"compiled kernels: cannot load: {kernels['reason']}")
        print("backends:")
        for row in rows:
            state = row.device if row.available else f"unavailable: {row.reason}"
            print(f"  {row.name:<4} {'ok  ' if row.available else 'NO  '} {state}")
        why = "; ".join(auto["passed_over"])
        print(f"  auto -> {auto['name'] or 'none'}" + (f" (passed over: {why})" if why else ""))
    return ExitCode.OK if any(r.available for r in rows) else ExitCode.NO_BACKEND
