"""``satbake bake PROBE... -o OUT``: bake each probe into ``OUT/<probe stem>/``.

PROBE may be a file, a folder (its probe files) or a glob.  Probes bake in parallel (``--jobs``)
within the ``--max-memory`` budget, through the content cache (``OUT/.satbake-cache``: an
unchanged probe is not baked again; ``--force`` rebuilds).  ``--scene`` skips what a glTF scene
or a USD stage does not use; with a USD stage and no PROBE, its dome lights are the probes.
Settings come from satbake.toml / [tool.satbake], SATBAKE_* variables and flags.
``--cluster ADDRESS`` bakes each probe as a task on Dask distributed instead (docs/distributed.md;
not with ``--jobs``: the workers' threads are the parallelism).
A failing probe never stops the others; each failure is reported on stderr (and in the ``--json``
summary).  Exit code: 0 all baked, 3 every probe was bad input, 6 some failed, 4/5 as named.
"""

# Building the parser (every command, ``--version`` included) needs only satbake.settings.  What
# running a bake needs (the config loader, the batch and the cluster, scenes) is imported by the
# functions that use it: at the top it would add about 0.1 s to every command's start-up.

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from satbake.errors import EXIT_CODES_HELP, ExitCode, SettingsError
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
    Settings,
)

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

    from satbake.config import Config
    from satbake.pipeline.scene import SceneNeeds
    from satbake.pipeline.usd_scene import StageAnalysis
    from satbake.service.batch import BakeResult

Item = TypeVar("Item", int, float)


def _comma_separated(
    convert: Callable[[str], Item], error: str
) -> Callable[[str], tuple[Item, ...]]:
    """An argparse type: ``1,2,,3`` -> ``(1, 2, 3)``; ``error`` (with ``{!r}`` for the text) when
    an item does not convert."""

    def parse(text: str) -> tuple[Item, ...]:
        try:
            return tuple(convert(x) for x in text.split(",") if x)
        except ValueError:
            raise argparse.ArgumentTypeError(error.format(text)) from None

    return parse


_csv_ints = _comma_separated(int, "expected comma-separated integers, not {!r}")
_csv_floats = _comma_separated(float, "expected comma-separated numbers, not {!r}")
_roughness = _comma_separated(float, "expected roughness values like 0,0.5,1: {!r}")


def _csv(text: str) -> tuple[str, ...]:
    return tuple(x for x in text.split(",") if x)


def _bytes(text: str) -> int:
    from satbake.config import parse_size  # lazy: start-up (see the top)

    try:
        return parse_size(text)
    except SettingsError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _out_arg(text: str) -> Path | str:
    """``-o``: a folder, or an fsspec URL kept as typed (``Path`` would fold its ``//``)."""
    from satbake.service.stores import is_url  # lazy: start-up (see the top)

    return text if is_url(text) else Path(text)


def add_settings_arguments(p: argparse.ArgumentParser) -> None:
    """Flags that map one-to-one onto :class:`satbake.settings.Settings` fields."""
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


def config_from_args(args: argparse.Namespace, **cli_options: object) -> Config:
    """The merged :class:`satbake.config.Config`: defaults < file < environment < flags
    (``cli_options``: the :class:`~satbake.config.PipelineOptions` flags, None when not given;
    ``--no-cache`` is ``cache=False``)."""
    from satbake.config import load_config  # lazy: start-up (see the top)

    if getattr(args, "no_cache", False):
        cli_options["cache"] = False
    options = {k: v for k, v in cli_options.items() if v is not None}
    return load_config(
        getattr(args, "config", None),
        cli=given_settings(args),
        cli_options=options,
        discover=not getattr(args, "no_config", False),
    )


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "bake",
        help="bake probes into faces, SATs and a manifest",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument(
        "probes",
        nargs="*",
        metavar="PROBE",
        help="probe files, folders or globs ('**' recurses); none: a USD --scene's dome lights",
    )
    p.add_argument(
        "-o", "--out", type=_out_arg, required=True, help="output folder, or an fsspec URL"
    )
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    add_settings_arguments(p)  # first: a --roughness there wins over add_skip_arguments' one
    add_pipeline_arguments(p)
    add_config_arguments(p)
    p.set_defaults(run=run)


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    """Work selection and execution: jobs, cache, scene skipping (docs/pipeline.md)."""
    run_group = p.add_argument_group("running")
    run_group.add_argument(
        "-j",
        "--jobs",
        type=int,
        metavar="N",
        help="parallel bakes (default: one per CPU; not with --cluster)",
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
    """``--scene``, ``--no-diffuse`` and ``--roughness`` (satbake.pipeline.scene)."""
    skip = p.add_argument_group("skipping work a scene does not need")
    skip.add_argument(
        "--scene",
        type=Path,
        metavar="FILE",
        help=".gltf/.glb or .usd/.usda/.usdc/.usdz: bake only what its materials use (a USD "
        "stage's dome lights are the probes when none is given; needs satbake[usd])",
    )
    skip.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="SET=VALUE",
        help="USD --scene: select VALUE of the variant set SET on every prim that has it "
        "(repeatable)",
    )
    skip.add_argument(
        "--apply-light-params",
        action="store_true",
        help="USD --scene: bake each dome light's color x intensity x 2^exposure into its "
        "probe (default: recorded in the manifest only)",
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


def check_jobs(args: argparse.Namespace, cluster: str | None) -> None:
    """``--jobs`` given on the command line with a cluster (``--cluster``, satbake.toml or
    ``SATBAKE_CLUSTER``) is a usage error: on a cluster the Dask workers' threads are the
    parallelism, and ignoring a flag typed on purpose would hide that.  A ``jobs`` from a config
    file or ``SATBAKE_JOBS`` is a default for local runs and is left unused."""
    if getattr(args, "jobs", None) is not None and cluster:
        raise SettingsError(
            f"--jobs and --cluster ({cluster}) cannot be combined: on a cluster the Dask "
            "workers' threads are the parallelism (dask worker --nthreads N)"
        )


def needs_from_args(args: argparse.Namespace, max_memory: int | None = None) -> SceneNeeds | None:
    """The :class:`satbake.pipeline.scene.SceneNeeds` of ``--scene`` and ``--no-diffuse`` (or
    None).  Scene textures are read within ``max_memory`` (``satbake.pipeline.scene.texture_cap``).
    """
    from satbake.pipeline.scene import analyse_scene, explicit_needs  # lazy: start-up

    scene = getattr(args, "scene", None)
    if scene and _is_usd(scene):
        needs: SceneNeeds | None = stage_from_args(args, max_memory).needs
    else:
        needs = analyse_scene(scene, max_memory=max_memory) if scene else None
    flags = explicit_needs(no_diffuse=getattr(args, "no_diffuse", False))
    if needs is not None and flags is not None:
        return needs.combine(flags)
    return needs or flags


def _is_usd(path: Path) -> bool:
    return path.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz")  # = usd_scene.USD_SUFFIXES


def stage_from_args(args: argparse.Namespace, max_memory: int | None = None) -> StageAnalysis:
    """The :class:`satbake.pipeline.usd_scene.StageAnalysis` of a USD ``--scene`` (with
    ``--variant``), read once per command."""
    cached = getattr(args, "_stage", None)
    if cached is not None:
        return cached
    from satbake.pipeline.usd_scene import analyse_stage, parse_variants  # lazy: pxr

    stage = analyse_stage(
        args.scene,
        variants=parse_variants(args.variant),
        max_memory=max_memory,
        apply_light_params=getattr(args, "apply_light_params", False),
    )
    args._stage = stage
    return stage


def _batches(
    args: argparse.Namespace, settings: Settings, needs: SceneNeeds | None
) -> list[tuple[list[str], Path, Settings, SceneNeeds | None]]:
    """(probes, OUT, settings, needs) of each batch: the command line's probes in one, or, with
    a USD stage and no PROBE, one per distinct dome-light probe (its projection and rotation)."""
    from satbake.pipeline.scene import SceneError, explicit_needs

    scene: Path | None = getattr(args, "scene", None)
    usd = scene is not None and _is_usd(scene)
    if getattr(args, "variant", None) and not usd:
        raise SettingsError("--variant needs a USD --scene (.usd, .usda, .usdc, .usdz)")
    if getattr(args, "apply_light_params", False) and not usd:
        raise SettingsError("--apply-light-params needs a USD --scene (.usd, .usda, .usdc, .usdz)")
    if args.probes:
        if usd and stage_from_args(args).probes and not args.quiet:
            print(
                f"satbake: note: {scene}: probes were given; its dome lights are not baked",
                file=sys.stderr,
            )
        return [(list(args.probes), args.out, settings, needs)]
    if not usd:
        raise SettingsError("no PROBE given (only a USD --scene's dome lights can stand in)")
    stage = stage_from_args(args)
    if stage.problems:
        raise SceneError(f"{scene}: {stage.problems[0]}")
    if not stage.probes:
        raise SceneError(f"{scene}: no dome light with a texture, and no PROBE given")
    flags = explicit_needs(no_diffuse=getattr(args, "no_diffuse", False))
    batches: list[tuple[list[str], Path, Settings, SceneNeeds | None]] = []
    seen: set[str] = set()
    for probe in stage.probes:
        own = stage.needs_for(probe)
        out: Path = args.out
        if probe.texture in seen:  # the same file turned another way: beside, not over, it
            out = args.out / probe.prims[0].strip("/").replace("/", "_")
        seen.add(probe.texture)
        batch_needs = own.combine(flags) if flags is not None else own
        batches.append(
            ([probe.texture], out, settings.replace(**probe.settings_changes()), batch_needs)
        )
    return batches


def run(args: argparse.Namespace) -> int:
    # lazy: start-up (see the top of this module)
    from satbake.config import CACHE_DIRNAME
    from satbake.formats.atomic import check_not_watched
    from satbake.service import batch, naming, stores
    from satbake.service.cluster import bake_cluster

    config = config_from_args(
        args, jobs=args.jobs, cache_dir=args.cache_dir, cluster=getattr(args, "cluster", None)
    )
    settings, options = config.settings, config.options
    check_jobs(args, options.cluster)
    needs = needs_from_args(args, settings.max_memory)
    if needs is not None and not args.quiet:
        for note in needs.notes:  # a texture not read and why, a material library...
            print(f"satbake: note: {args.scene}: {note}", file=sys.stderr)
    batches = _batches(args, settings, needs)
    store = stores.uses_store(args.probes or [], args.out)  # URLs (docs/distributed.md)
    if not stores.is_url(args.out):
        check_not_watched(args.out)  # exit 7: never replace a running daemon's results
    cache_dir: Path | str | None = None
    if store:
        cache_dir = stores.cache_location(args.out, options.cache_dir, options.cache)
    elif options.cache:
        cache_dir = Path(options.cache_dir) if options.cache_dir else args.out / CACHE_DIRNAME
    unmatched: list[str] = []
    planned = []
    for inputs, out, batch_settings, batch_needs in batches:
        probes, missing = (stores.expand_inputs if store else batch.expand_inputs)(inputs)
        unmatched += missing
        outside = stores.outside_outputs if store else batch.outside_outputs
        probes, own = outside(probes, out, cache_dir)
        if not args.quiet:
            for probe in own:
                print(f"satbake: note: {probe}: skipped, inside OUT or its cache", file=sys.stderr)
        planned.append((probes, out, batch_settings, batch_needs))
    total = sum(len(p[0]) for p in planned)
    progress = _Progress(total, enabled=not args.quiet and sys.stderr.isatty())

    def report(result: BakeResult) -> None:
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
        for probes, out, _, _ in planned
        for n in naming.plan(probes, naming.reserved_in(out, cache_dir))
        if n.renamed
    }
    if not args.quiet:
        for probe, why in renamed.items():
            print(f"satbake: note: {probe}: output folder renamed ({why})", file=sys.stderr)
    start = time.perf_counter()
    cluster: dict[str, int] = {}
    bake_batch = (
        partial(bake_cluster, address=options.cluster, info=cluster)
        if options.cluster
        else partial(stores.bake_in_process if store else batch.bake_many, jobs=options.jobs)
    )
    results: list[BakeResult] = []
    try:
        for probes, out, batch_settings, batch_needs in planned:
            results += bake_batch(
                probes,
                out,
                batch_settings,
                cache_dir=cache_dir,
                force=args.force,
                needs=batch_needs,
                on_result=report,
                log_level=logging.ERROR if args.quiet else logging.WARNING,
            )
    finally:
        progress.stop()
    entries = [
        {**r.to_json(), **({"renamed": renamed[r.probe]} if r.ok and r.probe in renamed else {})}
        for r in results
    ] + [
        {
            "probe": p,
            "ok": False,
            "exit_code": ExitCode.BAD_INPUT,
            "error": f"{p}: no probe file matches",
            "error_kind": "NoMatch",
        }
        for p in unmatched
    ]
    codes = [e["exit_code"] for e in entries]
    code = batch.overall_exit_code(codes) if codes else ExitCode.BAD_INPUT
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
                "jobs": cluster.get("threads") or options.jobs or batch.default_jobs(total),
                **({"cluster": options.cluster, **cluster} if options.cluster else {}),
                "cache_dir": None if cache_dir is None else str(cache_dir),
            },
            "scene": None if needs is None else needs.summary(),
            **(
                {"stage": args._stage.summary()}
                if getattr(args, "_stage", None) is not None
                else {}
            ),
        }
        print(json.dumps(summary, indent=2))
    return code


class _Progress:
    """A rich progress bar on a terminal; silent otherwise."""

    def __init__(self, total: int, enabled: bool) -> None:
        self._bar: Progress | None = None
        self._task: TaskID | None = None
        if enabled:
            from rich.progress import Progress  # only on a terminal: rich takes 0.1 s to load

            self._bar = Progress(transient=True)
            self._task = self._bar.add_task("baking", total=total)
            self._bar.start()

    def advance(self) -> None:
        if self._bar is not None and self._task is not None:
            self._bar.advance(self._task)

    def stop(self) -> None:
        if self._bar is not None:
            self._bar.stop()
