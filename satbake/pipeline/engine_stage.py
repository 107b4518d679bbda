"""The bake's engine-output stage: KTX2 / DDS cube chains and irradiance, the BRDF LUT, previews.

:class:`EngineStage` takes the prefilter stage's levels as arrays
(:class:`~satbake.pipeline.prefilter_stage.OutputLevel`): the cube chain levels (or the
dual-paraboloid ones, resampled) become one cube map whose mip k is level k (``docs/chains.md``:
the levels are computed at the mip sizes, so they are copied; a level of another size is
block-averaged or resampled), completed to 1 x 1 by 2 x 2 averages; containers and pixel types
per ``Settings.formats`` / ``pixel_type`` (``docs/engine-formats.md``).  Every file goes into the
bake's staging folder, so a failure leaves nothing half-written.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from satbake._version import __version__
from satbake.errors import OutputError
from satbake.formats.atomic import AtomicFile
from satbake.formats.brdf_lut import write_brdf_lut
from satbake.formats.cube_maps import write_cubemap
from satbake.formats.ktx2 import Ktx2Stream
from satbake.formats.previews import (
    Lookup,
    contact_sheet,
    cube_lookup,
    latlong,
    write_image,
    write_latlong,
)
from satbake.geometry import cube
from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.manifest import file_entry
from satbake.pipeline.plan import BakePlan
from satbake.pipeline.prefilter_stage import OutputLevel, PrefilterResult
from satbake.prefilter.brdf_lut import brdf_lut
from satbake.settings import Settings

__all__ = ["EngineResult", "EngineStage", "cached_brdf_lut", "lut_cache_dir"]

_log = logging.getLogger(__name__)
LUT_TOLERANCE = 1e-9  # a LUT cache above 1 by more than rounding is damaged


def _cube_block_average(faces: np.ndarray, factor: int) -> np.ndarray:
    """Solid-angle-weighted ``factor x factor`` block means of GL cube faces ``[6, S, S, 3]``."""
    size = faces.shape[1]
    out_size = size // factor
    omega = proj.cube_texel_solid_angles(size)
    w = omega.reshape(out_size, factor, out_size, factor)
    data = np.asarray(faces, np.float64).reshape(6, out_size, factor, out_size, factor, 3)
    total = np.einsum("aibj,faibjc->fabc", w, data)
    return np.asarray(total / w.sum(axis=(1, 3))[None, :, :, None], dtype=np.float32)


def _cube_level(level: OutputLevel, size: int) -> tuple[np.ndarray, str]:
    """One level at mip size ``size``, and how it was made (its source and resampling)."""
    if level.cube is not None:
        have = level.cube.shape[1]
        if have == size:
            return level.cube, f"{level.cube_path} as written"
        if have > size and have % size == 0:
            return (
                _cube_block_average(level.cube, have // size),
                f"{level.cube_path} averaged {have // size}x{have // size} (solid-angle weighted)",
            )
    if level.dp is not None:
        return (
            cube.from_dual_paraboloid(level.dp, level.dp_padding, size, 1),
            f"{level.dp_path} resampled bilinearly at the texel centres",
        )
    assert level.cube is not None
    dirs = cube.texel_directions(size)
    values = cube_lookup(level.cube)(dirs.reshape(-1, 3)).reshape(6, size, size, 3)
    return values.astype(np.float32), f"{level.cube_path} resampled bilinearly"


def _base_cube_size(level: OutputLevel) -> int:
    """Mip 0's size: the first level's cube, else the cube of its dual-paraboloid faces."""
    if level.cube is not None:
        return int(level.cube.shape[1])
    assert level.dp is not None
    return cube.cube_size(int(level.dp.shape[1]) - 2 * level.dp_padding)


def _mip_chain(levels: list[np.ndarray]) -> list[np.ndarray]:
    """Append box-averaged mips of the last level down to 1 x 1 (a complete mip chain)."""
    chain = list(levels)
    while chain[-1].shape[1] > 1:
        chain.append(_cube_block_average(chain[-1], 2))
    return chain


def open_chain_stream(
    folder: Path, settings: Settings, sizes: tuple[int, ...]
) -> Ktx2Stream | None:
    """A :class:`~satbake.formats.ktx2.Ktx2Stream` for the chain's KTX2 cube map, filled in level
    by level as the prefilter stage computes them, or None where it cannot: no KTX2 or no cube
    chain wanted, or cube levels (``sizes``, :attr:`BakePlan.cube_sizes`) that are not exactly
    the mips of level 0 (they are by design, docs/chains.md; otherwise the levels are averaged
    down afterwards).  The mips that complete the chain to 1 x 1 and the header are written by
    :func:`_write_cubes`.
    """
    outputs, layouts = set(settings.outputs), set(settings.chain_layouts)
    if "chain" not in outputs or "cube" not in layouts or "ktx2" not in settings.formats:
        return None
    base = sizes[0] if sizes else 0
    if not base or len(sizes) > base.bit_length():
        return None
    if any(size != max(1, base >> k) for k, size in enumerate(sizes)):
        return None
    full = [max(1, base >> k) for k in range(base.bit_length())]
    return Ktx2Stream(folder / f"chain_{settings.lobe}_cube.ktx2", full, settings.pixel_type)


def _write_cubes(
    folder: Path,
    stem: str,
    chain: list[np.ndarray],
    settings: Settings,
    fields: dict[str, Any],
    stream: Ktx2Stream | None = None,
) -> list[dict[str, Any]]:
    """The chain's KTX2 / DDS files; ``stream``: the KTX2 already partly written (completed with
    the levels it lacks, from ``chain``, if it is this file; dropped otherwise)."""
    entries = []
    for fmt in ("ktx2", "dds"):
        if fmt not in settings.formats:
            continue
        name = f"{stem}.{fmt}"
        sizes = [int(level.shape[1]) for level in chain]
        if (
            fmt == "ktx2"
            and stream is not None
            and (stream.path.name, stream.sizes) == (name, sizes)
        ):
            for k in stream.missing:
                stream.write_level(k, chain[k])
            stream.close()
        else:
            write_cubemap(folder / name, chain, fmt, settings.pixel_type)
        size = int(chain[0].shape[1])
        entries.append(
            file_entry(
                "cubemap",
                name,
                format=fmt,
                pixel_type=settings.pixel_type,
                texel_format=_TEXEL_FORMATS[fmt, settings.pixel_type],
                shape=[6, size, size, 4],
                layout="cube",
                convention="GL cube-map addressing (OpenGL 4.6 table 8.19), +X -X +Y -Y +Z -Z",
                **fields,
            )
        )
    return entries


_TEXEL_FORMATS = {
    ("ktx2", "half"): "VK_FORMAT_R16G16B16A16_SFLOAT",
    ("ktx2", "float"): "VK_FORMAT_R32G32B32A32_SFLOAT",
    ("dds", "half"): "DXGI_FORMAT_R16G16B16A16_FLOAT",
    ("dds", "float"): "DXGI_FORMAT_R32G32B32A32_FLOAT",
}


def _chain_cube_outputs(
    folder: Path,
    settings: Settings,
    levels: list[OutputLevel],
    skipped: list[dict[str, Any]],
    stream: Ktx2Stream | None,
) -> list[dict[str, Any]]:
    base = _base_cube_size(levels[0])
    if len(levels) > base.bit_length():
        skipped.append(
            {
                "what": "cubemap chain (ktx2/dds)",
                "why": f"{len(levels)} roughness levels need more mips than a {base}-texel "
                f"cube has ({base.bit_length()})",
            }
        )
        return []
    data, mips = [], []
    for level in levels:
        size = max(1, base >> level.index)
        faces, source = _cube_level(level, size)
        data.append(faces)
        mips.append(
            {
                "mip": level.index,
                "size": size,
                "level": level.index,
                "roughness": level.roughness,
                "source": source,
            }
        )
    full = _mip_chain(data)
    last = mips[-1]
    for k in range(len(data), len(full)):
        mips.append(
            {
                "mip": k,
                "size": int(full[k].shape[1]),
                "level": None,
                "roughness": last["roughness"],
                "source": f"mip {k - 1} averaged 2x2 (completes the chain)",
            }
        )
    lobe = levels[0].lobe
    fields = {
        "content": "chain",
        "lobe": lobe,
        "mips": mips,
        "lod": "mip k < levels holds roughness r_k; lod is piecewise linear in r",
    }
    return _write_cubes(folder, f"chain_{lobe}_cube", full, settings, fields, stream)


def _irradiance_cube_outputs(
    folder: Path, settings: Settings, level: OutputLevel
) -> list[dict[str, Any]]:
    size = _base_cube_size(level)
    data, source = _cube_level(level, size)
    full = _mip_chain([data])
    mips = [{"mip": 0, "size": size, "source": source}] + [
        {"mip": k, "size": int(full[k].shape[1]), "source": f"mip {k - 1} averaged 2x2"}
        for k in range(1, len(full))
    ]
    fields = {"content": "irradiance", "units": "E/pi (albedo-1 radiance)", "mips": mips}
    return _write_cubes(folder, "irradiance_cube", full, settings, fields)


def lut_cache_dir() -> Path:
    """Where computed BRDF LUTs are kept: ``$SATBAKE_LUT_CACHE``, else the user cache folder."""
    env = os.environ.get("SATBAKE_LUT_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "satbake" / "brdf_lut"


def cached_brdf_lut(size: int, samples: int, variant: str) -> tuple[np.ndarray, bool]:
    """:func:`satbake.prefilter.brdf_lut.brdf_lut` ``[size, size, 2]``, computed once per
    parameter set and kept in :func:`lut_cache_dir` (the LUT depends on nothing else).  Returns
    (lut, from cache)."""
    folder = lut_cache_dir()
    path = folder / f"{variant}_{size}x{size}_{samples}_v{__version__}_compiled.npy"
    try:
        lut = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        pass
    except (OSError, ValueError, EOFError) as exc:
        _log.warning("%s: unreadable BRDF LUT cache, recomputing: %s", path, exc)
    else:
        why = _lut_invalid(lut, size)
        if why is None:
            return lut, True
        _log.warning("%s: invalid BRDF LUT cache (%s), recomputing", path, why)
    lut = brdf_lut(size, size, samples, variant)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with AtomicFile(path) as file:
            np.save(file.file, lut)
    except (OSError, OutputError):
        pass  # an unwritable cache only costs the next bake the computation
    return lut, False


def _lut_invalid(lut: Any, size: int) -> str | None:
    """Why a loaded LUT cache is not a valid ``[size, size, 2]`` float64 LUT (None: it is)."""
    if not isinstance(lut, np.ndarray) or lut.shape != (size, size, 2):
        return f"shape {getattr(lut, 'shape', None)}, expected {(size, size, 2)}"
    if lut.dtype != np.float64:
        return f"dtype {lut.dtype}, expected float64"
    if not np.isfinite(lut).all():
        return f"{int(np.count_nonzero(~np.isfinite(lut)))} non-finite values"
    if lut.min() < 0.0 or lut.max() > 1.0 + LUT_TOLERANCE:
        return f"values in [{lut.min():.3g}, {lut.max():.3g}], expected [0, 1]"
    return None


def _brdf_outputs(folder: Path, settings: Settings) -> tuple[list[dict[str, Any]], bool]:
    size, samples, variant = settings.brdf_lut_size, settings.brdf_lut_samples, settings.brdf_lut
    lut, cached = cached_brdf_lut(size, samples, variant)
    fields = {
        "variant": variant,
        "samples": samples,
        "axes": "column i: n.v = (i + 1/2) / W; row j: perceptual roughness (j + 1/2) / H; "
        "row 0 (first in the file) smoothest",
        "use": "specular = prefiltered * (F0 * R + F90 * G)"
        if variant == "gltf"
        else "specular = prefiltered * mix(R, G, F0)",
    }
    write_brdf_lut(folder / "brdf_lut.exr", lut)
    write_brdf_lut(folder / "brdf_lut.png", lut)
    return [
        file_entry(
            "brdf_lut",
            "brdf_lut.exr",
            format="exr",
            pixel_type="float32",
            channels=["R", "G"],
            shape=[size, size, 2],
            **fields,
        ),
        file_entry(
            "brdf_lut",
            "brdf_lut.png",
            format="png",
            pixel_type="uint16",
            channels=["R", "G", "B=0"],
            shape=[size, size, 3],
            **fields,
        ),
    ], cached


PREVIEW_HEIGHT = 128  # lat-long previews are 2H x H


def _preview_outputs(
    folder: Path, settings: Settings, levels: list[OutputLevel], irradiance: OutputLevel | None
) -> list[dict[str, Any]]:
    sources: list[tuple[str, str, Lookup, str]] = []  # (label, stem, lookup, source file)
    for level in levels:
        label = f"{level.lobe} r={float(level.roughness or 0.0):.2f}"
        stem = f"preview_chain_{level.lobe}_{level.index:02d}"
        sources.append((label, stem, _lookup(level), level.path))
    if irradiance is not None:
        sources.append(
            ("irradiance E/pi", "preview_irradiance", _lookup(irradiance), irradiance.path)
        )
    if not sources:
        return []
    entries = []
    tiles = []
    ext = settings.preview_format
    for label, stem, lookup, source in sources:
        image = latlong(lookup, PREVIEW_HEIGHT)
        name = f"{stem}.{ext}"
        write_latlong(folder / name, image)
        entries.append(
            file_entry(
                "preview",
                name,
                kind="latlong",
                format=ext,
                pixel_type="rgbe" if ext == "hdr" else "float32",
                shape=list(image.shape),
                source=source,
                convention="conventions.md section 2 (equirect, row 0 looks up)",
            )
        )
        tiles.append((label, image))
    mean = float(np.mean(tiles[0][1] @ np.array([0.2126, 0.7152, 0.0722])))
    exposure = math.log2(0.18 / mean) if mean > 0.0 else 0.0
    sheet = contact_sheet(tiles, PREVIEW_HEIGHT, 4, exposure)
    write_image(folder / "preview_sheet.png", sheet, "uint8")
    entries.append(
        file_entry(
            "preview",
            "preview_sheet.png",
            kind="contact_sheet",
            format="png",
            pixel_type="uint8",
            shape=list(sheet.shape),
            exposure=exposure,
            tonemap="aces",
            tiles=[label for label, _ in tiles],
        )
    )
    return entries


def _lookup(level: OutputLevel) -> Lookup:
    """Radiance of a level by direction: its dual-paraboloid faces where it has them."""
    if level.dp is not None:
        faces, padding = level.dp.astype(np.float64), level.dp_padding
        return lambda dirs: pb.lookup(faces, padding, dirs)
    assert level.cube is not None
    return cube_lookup(level.cube)


@dataclass
class EngineResult:
    """What the engine stage wrote: manifest ``entries``, ``timings``, what it ``skipped`` and
    its manifest section (``brdf_lut``)."""

    entries: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    skipped: list[dict[str, Any]] = field(default_factory=list)
    sections: dict[str, Any] = field(default_factory=dict)


class EngineStage:
    """The engine outputs of one bake in its staging ``folder``: KTX2 / DDS cube maps (mip k =
    chain level k, completed to 1 x 1 by 2 x 2 averages), the BRDF LUT and previews.

    The owner of the chain's KTX2 stream: opened here (:func:`open_chain_stream`), filled by
    :meth:`stream_level` while the prefilter stage computes the levels, completed and closed by
    :meth:`finish`, and aborted on leaving the ``with`` block if it was not (a failed bake).
    """

    def __init__(self, folder: Path, settings: Settings, plan: BakePlan) -> None:
        self.folder, self.settings = folder, settings
        self._stream = open_chain_stream(folder, settings, plan.cube_sizes)

    def __enter__(self) -> EngineStage:
        return self

    def __exit__(self, *_: object) -> None:
        if self._stream is not None:
            self._stream.abort()  # a no-op once finish() closed it

    def stream_level(
        self, write_in_background: Callable[..., None], k: int, cube: np.ndarray
    ) -> None:
        """Hand chain level ``k``'s cube faces to the KTX2 stream, on the writer thread."""
        if self._stream is not None:
            write_in_background(self._stream.write_level, k, cube)

    def finish(self, prefiltered: PrefilterResult | None) -> EngineResult:
        """Write every engine output of the settings from the prefilter stage's levels."""
        settings, folder = self.settings, self.folder
        levels = prefiltered.levels if prefiltered is not None else []
        irradiance = prefiltered.irradiance if prefiltered is not None else None
        outputs = set(settings.outputs)
        result = EngineResult()
        if {"ktx2", "dds"} & set(settings.formats):
            t0 = time.perf_counter()
            if levels:
                result.entries += _chain_cube_outputs(
                    folder, settings, levels, result.skipped, self._stream
                )
            if irradiance is not None:
                result.entries += _irradiance_cube_outputs(folder, settings, irradiance)
            result.timings["cubemaps"] = time.perf_counter() - t0
        if "brdf_lut" in outputs:
            t0 = time.perf_counter()
            lut_entries, cached = _brdf_outputs(folder, settings)
            result.entries += lut_entries
            result.sections["brdf_lut"] = {"cached": cached, "cache": str(lut_cache_dir())}
            result.timings["brdf_lut"] = time.perf_counter() - t0
        if "preview" in outputs:
            t0 = time.perf_counter()
            result.entries += _preview_outputs(folder, settings, levels, irradiance)
            result.timings["preview"] = time.perf_counter() - t0
        return result
