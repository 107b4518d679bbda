"""The bake, top to bottom: probe -> faces -> tables -> prefilter -> engine files -> manifest.

:func:`bake` reads the probe (:mod:`satbake.source`), derives every size once
(:func:`~satbake.pipeline.plan.plan_bake`), resamples the faces, opens the backend once for the
table and prefilter stages, and writes everything into a staging folder that is renamed into
place at the end (:func:`~satbake.formats.atomic.staged_directory`).  Each stage hands its typed
result to the next; the manifest is built once, from all of them, as the last file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from satbake.errors import OutputError
from satbake.formats.atomic import staged_directory, write_json
from satbake.formats.exr import write_exr
from satbake.geometry.paraboloid import FACE_NAMES
from satbake.manifest import CONVENTION, MANIFEST_NAME, build_manifest, exr_entries
from satbake.pipeline.cache import Cache, CachingBackend, TableCache, input_sha256, result_class
from satbake.pipeline.engine_stage import EngineResult, EngineStage
from satbake.pipeline.plan import BakePlan, plan_bake
from satbake.pipeline.prefilter_stage import PrefilterResult, run_prefilter
from satbake.runtime.shader import write_bake_shaders
from satbake.sat import backends
from satbake.sat.tables import SatTable, plan_encoding
from satbake.settings import OUTPUT_KINDS, Settings
from satbake.source.faces import Faces, to_dual_paraboloid
from satbake.source.probe import Probe, load_probe

__all__ = ["bake", "build_tables", "load"]

_PREFILTER_OUTPUTS = frozenset({"chain", "irradiance", "sh"})


def load(probe_path: str | Path, settings: Settings) -> Probe:
    """Read the probe with the settings' reading options."""
    return load_probe(
        probe_path,
        settings.projection,
        layer=settings.layer,
        rotate=settings.rotate,
        flip_x=settings.flip_x,
        input_colorspace=settings.input_colorspace,
        working_space=settings.working_space,
        ocio_config=settings.ocio_config,
        allow_ldr=settings.allow_ldr,
        sanitize=settings.sanitize,
        keep_negative=settings.keep_negative,
        radiance_scale=settings.radiance_scale,
        max_bytes=settings.max_memory,
    )


def build_tables(
    faces: Faces, settings: Settings, max_width: int, backend: backends.Backend
) -> dict[tuple[int, int], SatTable]:
    """Every requested order for both faces: {(order, face): table}."""
    tables = {}
    for face in (0, 1):
        image = np.ascontiguousarray(faces.data[face])
        plans = [
            plan_encoding(image, order, settings.encoding, min(max_width, image.shape[0] // order))
            for order in settings.orders
        ]
        # One call per face: backends that can fuse orders sharing a quantisation do (cpu).
        built = backends.build_many(backend, image, plans)
        for order, table in zip(settings.orders, built, strict=True):
            tables[order, face] = table
    return tables


@contextlib.contextmanager
def _backend(settings: Settings, tables: TableCache | None) -> Iterator[Any]:
    """The bake's one backend, for the table and prefilter stages: through the SAT cache when
    there is one (:class:`~satbake.pipeline.cache.CachingBackend`, which answers the same calls as
    a :class:`~satbake.sat.backends.Backend`)."""
    if tables is None:
        with backends.open_backend(settings.backend) as backend:
            yield backend
    else:
        with CachingBackend(settings.backend, tables) as backend:
            yield backend


_PIPELINE_KEYWORDS = ("cache", "force", "needs", "input_name")


def bake(probe_path: str | Path, out_dir: str | Path, **settings: Any) -> dict[str, Any]:
    """Bake one probe into the folder ``out_dir`` (replaced atomically); returns the manifest.

    ``settings`` are :class:`~satbake.settings.Settings` fields, or ``settings=Settings(...)``.
    Pipeline keywords: ``cache`` (a folder or :class:`~satbake.pipeline.cache.Cache`; default None,
    no cache), ``force`` (ignore cached results and tables, rebuild and re-store them), ``needs``
    (a :class:`~satbake.pipeline.scene.SceneNeeds`: skip work the scene does not use, listed in
    ``skipped``), ``input_name`` (the input path the manifest records).
    """
    options = {k: settings.pop(k) for k in _PIPELINE_KEYWORDS if k in settings}
    config = settings.pop("settings", None) or Settings.from_mapping(settings)
    skipped: list[dict[str, Any]] = []
    extra: dict[str, Any] = {}
    if options.get("needs") is not None:
        config, skipped = options["needs"].apply(config)
        extra["scene"] = options["needs"].decision(config)
    name = str(options.get("input_name") or _input_name(probe_path))
    cache = options.get("cache")
    if cache is None:
        return _bake(probe_path, Path(out_dir), config, name, skipped, extra=extra)
    if not isinstance(cache, Cache):
        cache = Cache(cache)
    force = bool(options.get("force"))
    return _cached_bake(probe_path, Path(out_dir), config, name, skipped, cache, force, extra)


def _input_name(probe_path: Any) -> str:
    return str(Path(probe_path if isinstance(probe_path, (str, Path)) else probe_path[0]))


def _cached_bake(
    probe_path: str | Path,
    out_dir: Path,
    config: Settings,
    name: str,
    skipped: list[dict[str, Any]],
    cache: Cache,
    force: bool,
    extra: dict[str, Any],
) -> dict[str, Any]:
    """:func:`_bake` behind the content cache (``satbake.pipeline.cache``: keys, locks, reuse)."""
    try:
        sha = input_sha256(probe_path)
    except OSError:  # unreadable: the uncached bake raises the proper ProbeError
        return _bake(probe_path, out_dir, config, name, skipped, extra=extra)
    klass = result_class(config)
    key = cache.result_key(sha, config, klass)
    with cache.locked(out_dir, key):
        if not force:
            manifest = cache.unchanged(out_dir, key, name)
            if manifest is not None:
                return {**manifest, "cache": {**manifest["cache"], "outcome": "unchanged"}}
            try:
                manifest = cache.reuse(key, out_dir, name)
            except OSError as exc:
                raise OutputError(f"{out_dir}: cannot write: {exc.strerror or exc}") from exc
            if manifest is not None:
                return manifest
        tables = cache.tables(sha, klass, read=not force, probe=name)
        extra["cache"] = {"key": key, "outcome": "baked"}
        manifest = _bake(probe_path, out_dir, config, name, skipped, tables, extra)
        cache.store(key, out_dir)
    return manifest


def _bake(
    probe_path: str | Path,
    out_dir: Path,
    config: Settings,
    name: str,
    skipped: list[dict[str, Any]],
    table_cache: TableCache | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The stages, in order; each hands its result to the next, the manifest is the last file."""
    timings: dict[str, float] = {}
    start = time.perf_counter()
    with _timed(timings, "load"):
        probe = load(probe_path, config)
    plan = plan_bake(probe, config)
    with _timed(timings, "faces"):
        faces = to_dual_paraboloid(probe, plan.work_size, plan.padding, plan.supersample)
    with contextlib.ExitStack() as backend_scope:  # the backend: opened once, closed early
        backend: Any = None
        tables: dict[tuple[int, int], SatTable] = {}
        backend_info = {"name": "none", "device": ""}
        if "sat" in config.outputs:
            backend = backend_scope.enter_context(_backend(config, table_cache))
            with _timed(timings, "sat"):
                tables = build_tables(faces, config, plan.max_width, backend)
                backend_info = _backend_info(backend)
        with staged_directory(out_dir) as staging, EngineStage(staging, config, plan) as engine:
            with _timed(timings, "write"):
                files = _write_faces(staging, faces, probe, config)
                for order in config.orders if tables else ():
                    files += _write_tables(staging, order, tables, config)
            prefiltered: PrefilterResult | None = None
            if _PREFILTER_OUTPUTS & set(config.outputs):  # docs/chains.md
                if backend is None:  # opened inside the staging folder: an unwritable OUT first
                    backend = backend_scope.enter_context(_backend(config, table_cache))
                    backend_info = {"name": backend.name, "device": backend.device()}
                with _timed(timings, "prefilter"):
                    attributes = _common_attributes(probe, faces, plan.face_size)
                    prefiltered = run_prefilter(
                        staging,
                        faces,
                        config,
                        plan,
                        backend,
                        attributes,
                        probe,
                        on_cube=engine.stream_level,
                    )
                files += prefiltered.entries
                timings.update(prefiltered.timings)
            backend_scope.close()  # no stage below needs it: a failing close publishes nothing
            engine_result = engine.finish(prefiltered)
            files += engine_result.entries
            timings.update(engine_result.timings)
            if "shader" in config.outputs:
                with _timed(timings, "shader"):
                    files += _write_shaders(staging, faces, config, files)
            timings["total"] = time.perf_counter() - start
            manifest = build_manifest(
                input=_input_section(probe, name),
                layout=_layout_section(probe, faces, plan),
                backend=backend_info,
                settings=config.to_dict(),
                files=files,
                skipped=_skipped(config, skipped, engine_result.skipped),
                timings=timings,
                sections=_sections(engine_result, prefiltered, table_cache, extra or {}),
            )
            write_json(staging / MANIFEST_NAME, manifest)
    return manifest


@contextlib.contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    """Record the seconds the block took as ``timings[stage]``."""
    t0 = time.perf_counter()
    yield
    timings[stage] = time.perf_counter() - t0


def _write_shaders(
    folder: Path, faces: Faces, settings: Settings, files: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """The runtime shader, emitted for the files written so far (satbake.runtime.shader)."""
    layout = {"face_size": faces.size, "padding": faces.padding, "texels": faces.texels}
    return write_bake_shaders(
        folder, {**layout, "settings": settings.to_dict(), "files": files}, settings
    )


def _sections(
    engine: EngineResult,
    prefiltered: PrefilterResult | None,
    table_cache: TableCache | None,
    extra: dict[str, Any],
) -> dict[str, Any]:
    """The stages' own manifest sections: ``brdf_lut``, the caller's (``scene``, ``cache``),
    the table cache's counts and ``prefilter``."""
    sections = {**engine.sections, **extra}
    if table_cache is not None:
        sections["cache"] = {
            **sections.get("cache", {}),
            "tables_built": table_cache.builds,
            "tables_reused": table_cache.hits,
        }
    if prefiltered is not None:
        sections["prefilter"] = prefiltered.summary
    return sections


def _backend_info(backend: Any) -> dict[str, str]:
    if isinstance(backend, CachingBackend):
        return backend.info()
    return {"name": backend.name, "device": backend.device()}


def _skipped(
    settings: Settings, scene: list[dict[str, Any]], engine: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """What the bake did not make, and why: a scene's reason beats the generic one."""
    generic = [
        {"what": kind, "why": "not requested in outputs"}
        for kind in OUTPUT_KINDS
        if kind not in settings.outputs
    ] + engine
    explained = {entry["what"] for entry in scene}
    return scene + [entry for entry in generic if entry["what"] not in explained]


def _common_attributes(probe: Probe, faces: Faces, size: int | None = None) -> dict[str, Any]:
    return {
        "convention": CONVENTION,
        "working_space": probe.working_space,
        "face_size": size or faces.size,
        "padding": faces.padding,
    }


def _write_faces(
    folder: Path, faces: Faces, probe: Probe, settings: Settings
) -> list[dict[str, Any]]:
    """``faces.exr``, when the settings ask for the faces."""
    if "faces" not in settings.outputs:
        return []
    common = _common_attributes(probe, faces)
    parts = [(face, faces.data[f], {**common, "face": face}) for f, face in enumerate(FACE_NAMES)]
    write_exr(folder / "faces.exr", parts, settings.exr_compression)
    return exr_entries("face", "faces.exr", parts)


def _write_tables(
    folder: Path, order: int, tables: dict[tuple[int, int], SatTable], settings: Settings
) -> list[dict[str, Any]]:
    name = f"sat_order{order}.exr"
    entries = []
    parts = []
    for f, face in enumerate(FACE_NAMES):
        table = tables[order, f]
        info = table.plan.manifest()
        part = (face, table.data, {"face": face, **info})
        entries += exr_entries("sat", name, [part], **info)
        parts.append((face, _storable(table.data), part[2]))
    write_exr(folder / name, parts, settings.exr_compression)
    return entries


def _storable(data: np.ndarray) -> np.ndarray:
    """EXR holds float32/half/uint32: a float64 reference table is written as float32."""
    return data.astype(np.float32) if data.dtype == np.float64 else data


def _input_section(probe: Probe, name: str) -> dict[str, Any]:
    return {
        "path": name,
        "sha256": probe.sha256,
        "format": probe.file_format,
        "projection": probe.projection,
        "source_colorspace": probe.source_colorspace,
        "colour": {
            "source": probe.colour_source,
            "chromaticities": (
                None if probe.chromaticities is None else list(probe.chromaticities)
            ),
            "matrix": (
                None if probe.colour_matrix is None else [list(r) for r in probe.colour_matrix]
            ),
        },
        "report": _report_dict(probe),
    }


def _layout_section(probe: Probe, faces: Faces, plan: BakePlan) -> dict[str, Any]:
    """The faces' layout: ``face_size`` N, and ``working_face_size`` when the probe was resampled
    to smaller working faces (a cube-only chain: :attr:`BakePlan.work_size`)."""
    layout = {
        "working_space": probe.working_space,
        "ocio_config": probe.ocio_config,
        "face_size": plan.face_size,
        "padding": faces.padding,
        "texels": faces.texels,
        "max_width": plan.max_width,
        "supersample": faces.supersample,
        "resampling": faces.resampling,
    }
    if faces.size != plan.face_size:
        layout["working_face_size"] = faces.size
    return layout


def _report_dict(probe: Probe) -> dict[str, Any]:
    """The probe's validation report as JSON values (tuples as lists, non-finite floats as None)."""
    out: dict[str, Any] = {}
    for key, value in dataclasses.asdict(probe.report).items():
        if isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, float) and not math.isfinite(value):
            value = None
        out[key] = value
    return out
