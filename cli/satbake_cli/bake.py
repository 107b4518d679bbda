"""``satbake bake PROBE... -o OUT``: bake each probe into ``OUT/<probe stem>/``.

PROBE may be a file, a folder (its probe files) or a glob.  Probes bake in parallel (``--jobs``)
within the ``--max-memory`` budget, through the content cache (``OUT/.satbake-cache``: an
unchanged probe is not baked again; ``--force`` rebuilds).  ``--scene`` skips what a glTF scene
does not use.  Settings come from satbake.toml / [tool.satbake], SATBAKE_* variables and flags.
``--cluster ADDRESS`` bakes each probe as a task on Dask distributed instead (docs/distributed.md).
A failing probe never stops the others; each failure is reported on stderr (and in the ``--json``
summary).  Exit code: 0 all baked, 3 every probe was bad input, 6 some failed, 4/5 as named.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from satbake_cli import exitcodes


def _csv_ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, not {text!r}"
        ) from None


def _csv_floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x)
    except ValueError:
        message = f"expected comma-separated numbers, not {text!r}"
        raise argparse.ArgumentTypeError(message) from None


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
    from satbake.settings import (
        BACKEND_NAMES,
        BRDF_LUT_VARIANTS,
        CHAIN_LOBES,
        CHAIN_METHODS,
        DIFFUSE_METHODS,
        ENCODINGS,
        EXR_COMPRESSIONS,
        PIXEL_TYPES,
        PREVIEW_FORMATS,
        PROJECTIONS,
        QUALITIES,
    )

    read = p.add_argument_group("reading the probe")
    read.add_argument("--projection", choices=("auto", *PROJECTIONS), help="source projection")
    read.add_argument("--layer", help="EXR part name or channel prefix to read")
    read.add_argument("--rotate", type=float, metavar="DEG", help="rotate about +Y (degrees)")
    read.add_argument("--flip-x", action="store_true", default=None, help="mirror x")
    read.add_argument(
        "--input-colorspace", help="OCIO colour space of the file (default: its metadata)"
    )
    read.add_argument("--working-space", help="OCIO working space (default Linear Rec.709 (sRGB))")
    read.add_argument("--ocio-config", help="OCIO config (default ocio://default)")
    read.add_argument(
        "--allow-ldr", action="store_true", default=None, help="accept 8/16-bit images"
    )
    read.add_argument("--sanitize", action="store_true", default=None, help="replace NaN/Inf by 0")
    read.add_argument("--keep-negative", action="store_true", default=None, help="do not clamp < 0")
    read.add_argument(
        "--max-memory",
        type=_bytes,
        metavar="SIZE",
        help="memory budget (4G): parallel bakes share it; a larger probe is refused",
    )
    faces = p.add_argument_group("faces and tables")
    faces.add_argument("--face-size", type=int, metavar="N", help="texels across [-1, 1] (auto)")
    faces.add_argument("--padding", type=int, metavar="P", help="padding texels (from max width)")
    faces.add_argument(
        "--supersample",
        type=int,
        metavar="K",
        help="K x K samples per texel (cube, angular and mirror-ball probes; equirect probes are "
        "integrated exactly)",
    )
    faces.add_argument("--orders", type=_csv_ints, metavar="1,2", help="SAT orders to build")
    faces.add_argument("--encoding", choices=ENCODINGS, help="SAT encoding (default wrap)")
    faces.add_argument("--max-width", type=int, metavar="W", help="widest kernel (N/8)")
    faces.add_argument("--backend", choices=BACKEND_NAMES, help="where tables are built (auto)")
    chains = p.add_argument_group("roughness chains and irradiance (docs/chains.md)")
    chains.add_argument("--lobe", choices=CHAIN_LOBES, help="chain lobe (default ggx)")
    chains.add_argument("--levels", type=int, metavar="K", help="levels r_k = k/(K-1) (default 6)")
    chains.add_argument(
        "--roughness",
        type=_csv_floats,
        metavar="0,0.25,...",
        help="explicit roughness levels (overrides --levels)",
    )
    chains.add_argument(
        "--chain-layouts",
        type=_csv,
        metavar="dual-paraboloid,cube",
        help="chain / irradiance layouts to write (both)",
    )
    chains.add_argument(
        "--chain-method",
        choices=CHAIN_METHODS,
        help="auto (fitted SAT mixtures; default) or paper (one tent per texel)",
    )
    chains.add_argument(
        "--quality",
        choices=QUALITIES,
        help="default (4 texels across each lobe's median radius) or draft (2: the r <= 0.3 "
        "levels 4x cheaper, about 1.5x the error; docs/chains.md)",
    )
    chains.add_argument(
        "--diffuse-method", choices=DIFFUSE_METHODS, help="irradiance method (default brute)"
    )
    chains.add_argument(
        "--light-threshold",
        type=float,
        metavar="X",
        help="texels above X times the mean luminance are exact lights (8)",
    )
    out = p.add_argument_group("outputs")
    out.add_argument(
        "--outputs",
        type=_csv,
        metavar="faces,sat,...",
        help="what to write (default all: faces,sat,chain,irradiance,sh,shader,brdf_lut,preview)",
    )
    out.add_argument("--exr-compression", choices=EXR_COMPRESSIONS, help="EXR compression (zip)")
    engine = p.add_argument_group("engine outputs (docs/outputs.md, docs/runtime-shader.md)")
    engine.add_argument(
        "--format",
        dest="formats",
        type=_csv,
        metavar="exr,ktx2,dds",
        help="cube chain / irradiance containers (default all; EXR always)",
    )
    engine.add_argument("--pixel-type", choices=PIXEL_TYPES, help="KTX2 / DDS texels (half)")
    engine.add_argument(
        "--shader-languages",
        type=_csv,
        metavar="glsl,hlsl,msl",
        help="runtime shader languages (glsl; hlsl/msl need glslang, spirv-cross)",
    )
    engine.add_argument("--brdf-lut", choices=BRDF_LUT_VARIANTS, help="BRDF LUT variant (gltf)")
    engine.add_argument("--brdf-lut-size", type=int, metavar="N", help="LUT texels a side (128)")
    engine.add_argument(
        "--brdf-lut-samples",
        type=int,
        metavar="N",
        help="samples per LUT texel (4096; computed once, then cached)",
    )
    engine.add_argument(
        "--preview-format", choices=PREVIEW_FORMATS, help="lat-long previews: hdr (Radiance) or exr"
    )


def given_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The Settings fields given as flags (those left out keep the lower layers' values)."""
    import dataclasses

    from satbake.settings import Settings

    names = {f.name for f in dataclasses.fields(Settings)}
    return {k: v for k, v in vars(args).items() if k in names and v is not None}


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """``--config`` / ``--no-config`` (satbake.config: defaults < file < SATBAKE_* < flags)."""
    group = p.add_argument_group("configuration")
    group.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="satbake.toml or pyproject.toml ([tool.satbake]); default: found from the cwd up",
    )
    group.add_argument(
        "--no-config", action="store_true", help="ignore config files (SATBAKE_* still apply)"
    )


def config_from_args(args: argparse.Namespace, **cli_options: Any) -> Any:
    """The merged :class:`satbake.config.Config`: defaults < file < environment < flags."""
    from satbake.config import load_config

    options = {k: v for k, v in cli_options.items() if v is not None}
    return load_config(
        getattr(args, "config", None),
        cli=given_settings(args),
        cli_options=options,
        discover=not getattr(args, "no_config", False),
    )


def settings_from_args(args: argparse.Namespace) -> Any:
    """Settings from the config file, the environment and the flags that were given."""
    return config_from_args(args).settings


def register(sub: Any) -> None:
    p = sub.add_parser(
        "bake",
        help="bake probes into faces, SATs and a manifest",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=exitcodes.HELP,
    )
    p.add_argument(
        "probes", nargs="+", metavar="PROBE", help="probe files, folders or globs ('**' recurses)"
    )
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    add_settings_arguments(p)  # first: a --roughness there wins over add_skip_arguments' one
    add_pipeline_arguments(p)
    add_config_arguments(p)
    p.set_defaults(run=run)


def _roughness(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected roughness values like 0,0.5,1: {text!r}"
        ) from None


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    """Work selection and execution: jobs, cache, scene skipping (docs/pipeline.md)."""

    run_group = p.add_argument_group("running")
    run_group.add_argument(
        "-j", "--jobs", type=int, metavar="N", help="parallel bakes (default: one per CPU)"
    )
    run_group.add_argument(
        "--force", action="store_true", help="rebuild even when the cache holds the result"
    )
    run_group.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="bake on Dask distributed: tcp://HOST:PORT of a scheduler, or local:N worker "
        "processes (OUT on a file system every worker sees; docs/distributed.md)",
    )
    run_group.add_argument(
        "--cache-dir", type=Path, metavar="DIR", help="content cache (default OUT/.satbake-cache)"
    )
    run_group.add_argument("--no-cache", action="store_true", help="do not use the content cache")
    add_skip_arguments(p)


def add_skip_arguments(p: argparse.ArgumentParser) -> None:
    """``--scene``, ``--no-diffuse`` and ``--roughness`` (satbake.scene)."""
    import dataclasses

    from satbake.settings import Settings

    skip = p.add_argument_group("skipping work a scene does not need")
    skip.add_argument(
        "--scene", type=Path, metavar="FILE", help=".gltf/.glb: bake only what its materials use"
    )
    skip.add_argument(
        "--no-diffuse", action="store_true", help="skip diffuse irradiance outputs (irradiance, sh)"
    )
    fields = {f.name for f in dataclasses.fields(Settings)}
    taken = {o for a in p._actions for o in a.option_strings}
    if "roughness" in fields and "--roughness" not in taken:
        skip.add_argument(
            "--roughness", type=_roughness, metavar="R,R,..", help="chain levels (roughness)"
        )


def _destinations(probes: list[Path], out: Path) -> list[Path]:
    """OUT/<name> per probe (satbake.naming: safe, unique, deterministic)."""
    from satbake.batch import destinations

    return destinations(probes, out)


def needs_from_args(args: argparse.Namespace, max_memory: int | None = None) -> Any:
    """The :class:`satbake.scene.SceneNeeds` of ``--scene`` and ``--no-diffuse`` (or None).

    Scene textures are read within ``max_memory`` (``satbake.scene.texture_cap``).
    """
    from satbake.scene import analyse_scene, explicit_needs

    scene = getattr(args, "scene", None)
    needs = analyse_scene(scene, max_memory=max_memory) if scene else None
    flags = explicit_needs(no_diffuse=getattr(args, "no_diffuse", False))
    if needs is not None and flags is not None:
        return needs.combine(flags)
    return needs or flags


def run(args: argparse.Namespace) -> int:
    from satbake import batch, naming
    from satbake.config import CACHE_DIRNAME

    config = config_from_args(
        args, jobs=args.jobs, cache_dir=args.cache_dir, cluster=getattr(args, "cluster", None)
    )
    settings, options = config.settings, config.options
    needs = needs_from_args(args, settings.max_memory)
    if needs is not None and not args.quiet:
        for note in needs.notes:  # a texture not read and why, a material library...
            print(f"satbake: note: {args.scene}: {note}", file=sys.stderr)
    from satbake.staging import check_not_watched

    check_not_watched(args.out)  # exit 7: never replace a running daemon's results
    probes, unmatched = batch.expand_inputs(args.probes)
    cache_dir = None
    if options.cache and not args.no_cache:
        cache_dir = Path(options.cache_dir) if options.cache_dir else args.out / CACHE_DIRNAME
    probes, own = batch.outside_outputs(probes, args.out, cache_dir)
    if not args.quiet:
        for probe in own:
            print(f"satbake: note: {probe}: skipped, inside OUT or its cache", file=sys.stderr)
    progress = _Progress(len(probes), enabled=not args.quiet and sys.stderr.isatty())

    def report(result: Any) -> None:
        progress.advance()
        if not result.ok:
            print(f"satbake: error: {result.error}", file=sys.stderr)
        elif not args.quiet and not args.json:
            print(
                f"{result.probe} -> {result.out}/ ({result.backend or 'no tables'}, "
                f"{result.outcome}, {result.seconds:.2f} s)"
            )

    for pattern in unmatched:
        print(f"satbake: error: {pattern}: no probe file matches", file=sys.stderr)
    renamed = {
        n.probe: n.renamed
        for n in naming.plan(probes, naming.reserved_in(args.out, cache_dir))
        if n.renamed
    }
    if not args.quiet:
        for probe, why in renamed.items():
            print(f"satbake: note: {probe}: output folder renamed ({why})", file=sys.stderr)
    start = time.perf_counter()
    cluster: dict[str, Any] = {}
    common: dict[str, Any] = dict(
        cache_dir=cache_dir,
        force=args.force,
        needs=needs,
        on_result=report,
        log_level=logging.ERROR if args.quiet else logging.WARNING,
    )
    try:
        if options.cluster:
            from satbake.cluster import bake_cluster

            results = bake_cluster(
                probes, args.out, settings, address=options.cluster, info=cluster, **common
            )
        else:
            results = batch.bake_many(probes, args.out, settings, jobs=options.jobs, **common)
    finally:
        progress.stop()
    entries = [
        {**r.to_json(), **({"renamed": renamed[r.probe]} if r.ok and r.probe in renamed else {})}
        for r in results
    ] + [
        {
            "probe": p,
            "ok": False,
            "exit_code": exitcodes.BAD_INPUT,
            "error": f"{p}: no probe file matches",
            "error_kind": "NoMatch",
        }
        for p in unmatched
    ]
    codes = [e["exit_code"] for e in entries]
    code = _overall(codes) if codes else exitcodes.BAD_INPUT
    if args.json:
        outcomes = [r.outcome for r in results if r.ok]
        summary = {
            "exit_code": code,
            "results": entries,
            "summary": {
                "probes": len(entries),
                "ok": sum(1 for e in entries if e["ok"]),
                "failed": sum(1 for e in entries if not e["ok"]),
                **{kind: outcomes.count(kind) for kind in ("baked", "reused", "unchanged")},
                "renamed": sum(1 for e in entries if "renamed" in e),
                "seconds": round(time.perf_counter() - start, 3),
                "jobs": cluster.get("threads") or options.jobs or batch.default_jobs(len(probes)),
                **({"cluster": options.cluster, **cluster} if options.cluster else {}),
                "cache_dir": None if cache_dir is None else str(cache_dir),
            },
            "scene": None if needs is None else needs.summary(),
        }
        print(json.dumps(summary, indent=2))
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
