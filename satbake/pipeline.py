"""The bake pipeline, top to bottom: probe -> faces -> tables -> files + manifest.

``bake = write . tables . to_dual_paraboloid . load_probe``, with the backend opened around the
table stage.  Everything is written into a staging folder that is renamed into place at the end.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from satbake import __version__, backends
from satbake.cache import Cache, CachingBackend, TableCache, input_sha256, result_class
from satbake.errors import OutputError
from satbake.manifest import CONVENTION, MANIFEST_NAME, MANIFEST_VERSION, file_entry
from satbake.paraboloid import (
    FACE_NAMES,
    WORKING_SPACING,
    Faces,
    choose_supersample,
    padding_for,
    to_dual_paraboloid,
)
from satbake.probe import Probe, load_probe
from satbake.sat import SatTable, plan_encoding
from satbake.settings import OUTPUT_KINDS, Settings
from satbake.writers import staged_directory, write_exr, write_json


def auto_face_size(probe: Probe) -> int:
    """Largest power of two <= 4 / texel_angle, clamped to [64, 2048].

    A face texel spans 4 / N radians at the face centre (its widest), so this gives about one face
    texel per source texel there: 512 for a 1024 x 512 equirect (texel 2 pi / 1024).
    """
    target = 4.0 / max(probe.texel_angle, 1e-9)
    return int(min(2048, max(64, 2 ** math.floor(math.log2(target)))))


def face_layout(probe: Probe, settings: Settings) -> tuple[int, int, int]:
    """(N, P, max_width) for this probe and settings."""
    size = settings.face_size or auto_face_size(probe)
    max_width = settings.max_width or max(1, size // 8)
    padding = settings.padding
    if padding is None and not {"sat", "faces"} & set(settings.outputs):
        padding = 1  # nothing reads the faces' pad but the 1-texel ring of the r = 0 level
    if padding is None:
        padding = padding_for(max(settings.orders), max_width)
    return size, padding, max_width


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


def _open_backend(settings: Settings, tables: TableCache | None) -> Any:
    """The backend for a stage: through the SAT cache when there is one (satbake.cache)."""
    if tables is None:
        return backends.open_backend(settings.backend)
    return CachingBackend(settings.backend, tables)


_PIPELINE_KEYWORDS = ("cache", "force", "needs", "input_name")


def bake(probe_path: str | Path, out_dir: str | Path, **settings: Any) -> dict[str, Any]:
    """Bake one probe into the folder ``out_dir`` (replaced atomically); returns the manifest.

    ``settings`` are :class:`~satbake.settings.Settings` fields, or ``settings=Settings(...)``.
    Pipeline keywords: ``cache`` (a folder or :class:`~satbake.cache.Cache`; default None, no
    cache), ``force`` (ignore cached results and tables, rebuild and re-store them), ``needs``
    (a :class:`~satbake.scene.SceneNeeds`: skip work the scene does not use, listed in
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
    """:func:`_bake` behind the content cache (``satbake.cache``: keys, locks, reuse)."""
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
    timings: dict[str, float] = {}
    start = time.perf_counter()
    probe = load(probe_path, config)
    timings["load"] = time.perf_counter() - start

    size, padding, max_width = face_layout(probe, config)
    work_size = size
    if "chain" in config.outputs:  # (satbake.chain loads its kernels: only when it is used)
        from satbake.chain import working_face_size

        work_size = working_face_size(config, size)
    supersample = config.supersample
    if supersample is None and work_size != size:  # working faces, averaged down again
        supersample = choose_supersample(probe, work_size, WORKING_SPACING)
    t0 = time.perf_counter()
    faces = to_dual_paraboloid(probe, work_size, padding, supersample)
    timings["faces"] = time.perf_counter() - t0

    tables: dict[tuple[int, int], SatTable] = {}
    backend_info = {"name": "none", "device": ""}
    if "sat" in config.outputs:
        t0 = time.perf_counter()
        with _open_backend(config, table_cache) as backend:
            tables = build_tables(faces, config, max_width, backend)
            if isinstance(backend, CachingBackend):
                backend_info = backend.info()
            else:
                backend_info = {"name": backend.name, "device": backend.device()}
        timings["sat"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    files: list[dict[str, Any]] = []
    with staged_directory(out_dir) as staging:
        if "faces" in config.outputs:
            files += _write_faces(staging, faces, probe, config)
        for order in config.orders if tables else ():
            files += _write_tables(staging, order, tables, config)
        timings["write"] = time.perf_counter() - t0
        prefilter = None
        written: dict[str, dict[str, np.ndarray]] = {}  # the chain stage's EXR arrays
        stream = None  # the chain's KTX2, written while the chain is computed
        try:
            if {"chain", "irradiance", "sh"} & set(config.outputs):  # satbake.chain (chains.md)
                from satbake.chain import bake_stage, cube_level_sizes

                if "chain" in config.outputs:
                    from satbake.engine_outputs import open_chain_stream

                    stream = open_chain_stream(staging, config, cube_level_sizes(config, size))
                t0 = time.perf_counter()
                with _open_backend(config, table_cache) as backend:
                    if backend_info["name"] == "none":
                        backend_info = {"name": backend.name, "device": backend.device()}
                    entries, stage_timings, prefilter = bake_stage(
                        staging,
                        faces,
                        config,
                        backend,
                        _common_attributes(probe, faces, size),
                        probe,
                        base_size=size,
                        written=written,
                        on_cube=None if stream is None else stream.write_level,
                    )
                files += entries
                timings.update(stage_timings)
                timings["prefilter"] = time.perf_counter() - t0
            engine = _engine_outputs(staging, config, faces, files, timings, written, stream)
        finally:
            if stream is not None:
                stream.abort()  # failed or unused (a no-op once the engine stage closed it)
        timings["total"] = time.perf_counter() - start
        manifest = _manifest(probe, config, faces, max_width, backend_info, files, timings)
        if faces.size != size:  # cube-only chain: smaller working faces (chain.working_face_size)
            manifest["face_size"] = size
            manifest["working_face_size"] = faces.size
        manifest["skipped"] += engine["skipped"]
        manifest.update(engine["extra"])
        manifest["input"]["path"] = name
        explained = {entry["what"] for entry in skipped}  # a scene's reason beats the generic one
        manifest["skipped"] = skipped + [
            e for e in manifest["skipped"] if e["what"] not in explained
        ]
        manifest.update(extra or {})
        if table_cache is not None:
            manifest["cache"] = {
                **manifest.get("cache", {}),
                "tables_built": table_cache.builds,
                "tables_reused": table_cache.hits,
            }
        if prefilter is not None:
            manifest["prefilter"] = prefilter
        write_json(staging / MANIFEST_NAME, manifest)
    return manifest


def _engine_outputs(
    folder: Path,
    config: Settings,
    faces: Faces,
    files: list[dict[str, Any]],
    timings: dict,
    written: dict[str, dict[str, np.ndarray]],
    stream: Any = None,
) -> dict[str, Any]:
    """KTX2 / DDS cubes, BRDF LUT, previews (satbake.runtime) and the runtime shader
    (satbake.shader) from what the bake wrote; appends their entries to ``files``."""
    from satbake.engine_outputs import write_engine_outputs

    entries, stage_timings, skipped, extra = write_engine_outputs(
        folder, config, files, written, stream
    )
    files += entries
    timings.update(stage_timings)
    if "shader" in config.outputs:
        from satbake.shader import write_bake_shaders

        t0 = time.perf_counter()
        layout = {"face_size": faces.size, "padding": faces.padding, "texels": faces.texels}
        bake = {**layout, "settings": config.to_dict(), "files": files}
        files += write_bake_shaders(folder, bake, config)
        timings["shader"] = time.perf_counter() - t0
    return {"skipped": skipped, "extra": extra}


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
    name = "faces.exr"
    parts = [
        (FACE_NAMES[f], faces.data[f], {**_common_attributes(probe, faces), "face": FACE_NAMES[f]})
        for f in (0, 1)
    ]
    write_exr(folder / name, parts, settings.exr_compression)
    shape = list(faces.data.shape[1:])
    return [
        file_entry(
            "face",
            name,
            part=FACE_NAMES[f],
            face=FACE_NAMES[f],
            format="exr",
            pixel_type="float32",
            shape=shape,
        )
        for f in (0, 1)
    ]


def _write_tables(
    folder: Path, order: int, tables: dict[tuple[int, int], SatTable], settings: Settings
) -> list[dict[str, Any]]:
    name = f"sat_order{order}.exr"
    parts, entries = [], []
    for f in (0, 1):
        table = tables[order, f]
        info = table.plan.manifest()
        parts.append((FACE_NAMES[f], table.data, {"face": FACE_NAMES[f], **info}))
        pixel_type = "uint32" if table.data.dtype == np.uint32 else "float32"
        entries.append(
            file_entry(
                "sat",
                name,
                part=FACE_NAMES[f],
                face=FACE_NAMES[f],
                format="exr",
                pixel_type=pixel_type,
                shape=list(table.data.shape),
                **info,
            )
        )
    write_exr(folder / name, [(n, _storable(d), a) for n, d, a in parts], settings.exr_compression)
    return entries


def _storable(data: np.ndarray) -> np.ndarray:
    """EXR holds float32/half/uint32: a float64 reference table is written as float32."""
    return data.astype(np.float32) if data.dtype == np.float64 else data


def _manifest(
    probe: Probe,
    settings: Settings,
    faces: Faces,
    max_width: int,
    backend_info: dict[str, str],
    files: list[dict[str, Any]],
    timings: dict[str, float],
) -> dict[str, Any]:
    skipped = [
        {"what": kind, "why": "not requested in outputs"}
        for kind in OUTPUT_KINDS
        if kind not in settings.outputs
    ]
    return {
        "satbake_version": __version__,
        "manifest_version": MANIFEST_VERSION,
        "convention": CONVENTION,
        "input": {
            "path": str(probe.path),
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
        },
        "working_space": probe.working_space,
        "ocio_config": probe.ocio_config,
        "face_size": faces.size,
        "padding": faces.padding,
        "texels": faces.texels,
        "max_width": max_width,
        "supersample": faces.supersample,
        "resampling": faces.resampling,
        "backend": backend_info,
        "settings": settings.to_dict(),
        "files": files,
        "skipped": skipped,
        "timings": {k: round(v, 6) for k, v in timings.items()},
    }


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
