"""The bake's engine-output stage: KTX2 / DDS cube chains and irradiance, the BRDF LUT, previews.

Runs after the chain stage (``satbake.pipeline``) on what it wrote: the cube chain levels (or the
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
from pathlib import Path
from typing import Any

import numpy as np

from satbake import paraboloid as pb

__all__ = ["cached_brdf_lut", "lut_cache_dir", "write_engine_outputs"]

_log = logging.getLogger(__name__)
LUT_TOLERANCE = 1e-9  # a LUT cache above 1 by more than rounding is damaged


def _cube_block_average(faces: np.ndarray, factor: int) -> np.ndarray:
    """Solid-angle-weighted ``factor x factor`` block means of GL cube faces ``[6, S, S, 3]``."""
    from satbake import projections as proj

    size = faces.shape[1]
    out_size = size // factor
    omega = proj.cube_texel_solid_angles(size)
    w = omega.reshape(out_size, factor, out_size, factor)
    data = np.asarray(faces, np.float64).reshape(6, out_size, factor, out_size, factor, 3)
    total = np.einsum("aibj,faibjc->fabc", w, data)
    return np.asarray(total / w.sum(axis=(1, 3))[None, :, :, None], dtype=np.float32)


Written = dict[str, dict[str, np.ndarray]]  # file name -> part -> the array the EXR holds


def _read_faces(
    folder: Path, entries: list[dict[str, Any]], names: tuple[str, ...], written: Written
) -> np.ndarray:
    """The faces of one EXR's ``entries`` in ``names`` order: from ``written`` when the bake
    handed its arrays over, else read back from the file."""
    from satbake.writers import read_exr_parts

    name = entries[0]["path"]
    if name in written:
        by_face = {e["face"]: written[name][e["part"]] for e in entries}
    else:
        parts = read_exr_parts(folder / name)
        by_face = {e["face"]: parts[e["part"]][0] for e in entries}
    return np.stack([np.asarray(by_face[name], dtype=np.float32) for name in names])


def _cube_level(
    folder: Path,
    cube_entries: list[dict[str, Any]],
    dp_entries: list[dict[str, Any]],
    size: int,
    written: Written,
) -> tuple[np.ndarray, str]:
    """One level at mip size ``size``, and how it was made (its source and resampling)."""
    from satbake import cube
    from satbake.cube import CUBE_FACE_NAMES
    from satbake.previews import cube_lookup

    if cube_entries:
        faces = _read_faces(folder, cube_entries, CUBE_FACE_NAMES, written)
        have = faces.shape[1]
        if have == size:
            return faces, f"{cube_entries[0]['path']} as written"
        if have > size and have % size == 0:
            return (
                _cube_block_average(faces, have // size),
                f"{cube_entries[0]['path']} averaged {have // size}x{have // size}"
                " (solid-angle weighted)",
            )
    if dp_entries:
        dp = _read_faces(folder, dp_entries, pb.FACE_NAMES, written)
        padding = int(dp_entries[0]["padding"])
        return (
            cube.from_dual_paraboloid(dp, padding, size, 1),
            f"{dp_entries[0]['path']} resampled bilinearly at the texel centres",
        )
    faces = _read_faces(folder, cube_entries, CUBE_FACE_NAMES, written)
    dirs = cube.texel_directions(size)
    values = cube_lookup(faces)(dirs.reshape(-1, 3)).reshape(6, size, size, 3)
    return values.astype(np.float32), f"{cube_entries[0]['path']} resampled bilinearly"


def _group(files: list[dict[str, Any]], role: str) -> dict[tuple[int, str], list[dict[str, Any]]]:
    out: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for entry in files:
        if entry["role"] == role and entry.get("format", "exr") == "exr":
            out.setdefault((int(entry.get("level", 0)), entry["layout"]), []).append(entry)
    return out


def _mip_chain(levels: list[np.ndarray]) -> list[np.ndarray]:
    """Append box-averaged mips of the last level down to 1 x 1 (a complete mip chain)."""
    chain = list(levels)
    while chain[-1].shape[1] > 1:
        chain.append(_cube_block_average(chain[-1], 2))
    return chain


def open_chain_stream(folder: str | Path, settings: Any, sizes: list[int]) -> Any:
    """A :class:`~satbake.ktx2.Ktx2Stream` for the chain's KTX2 cube map, which the chain stage
    fills in level by level (``satbake.chain.bake_stage``'s ``on_cube``), or None where it cannot:
    no KTX2 or no cube chain wanted, or cube levels (``sizes``, from
    :func:`satbake.chain.cube_level_sizes`) that are not exactly the mips of level 0 (they are
    by design, docs/chains.md; otherwise the levels are averaged down here afterwards).  The
    mips that complete the chain to 1 x 1 and the header are written by :func:`_write_cubes`.
    """
    from satbake.ktx2 import Ktx2Stream

    outputs, layouts = set(settings.outputs), set(settings.chain_layouts)
    if "chain" not in outputs or "cube" not in layouts or "ktx2" not in settings.formats:
        return None
    base = sizes[0] if sizes else 0
    if not base or len(sizes) > base.bit_length():
        return None
    if any(size != max(1, base >> k) for k, size in enumerate(sizes)):
        return None
    full = [max(1, base >> k) for k in range(base.bit_length())]
    return Ktx2Stream(Path(folder) / f"chain_{settings.lobe}_cube.ktx2", full, settings.pixel_type)


def _write_cubes(
    folder: Path,
    stem: str,
    chain: list[np.ndarray],
    settings: Any,
    fields: dict[str, Any],
    stream: Any = None,
) -> list[dict[str, Any]]:
    """The chain's KTX2 / DDS files; ``stream``: the KTX2 already partly written (completed with
    the levels it lacks, from ``chain``, if it is this file; dropped otherwise)."""
    from satbake.engine_formats import write_cubemap
    from satbake.manifest import file_entry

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


def _cube_outputs(
    folder: Path,
    settings: Any,
    files: list[dict[str, Any]],
    skipped: list[dict[str, Any]],
    written: Written,
    stream: Any = None,
) -> list[dict[str, Any]]:
    entries: list[dict[str, Any]] = []
    chain = _group(files, "chain")
    if chain:
        indices = sorted({k for k, _ in chain})
        first = chain.get((indices[0], "cube")) or chain[indices[0], "dual-paraboloid"]
        from satbake.cube import cube_size

        base = (
            int(first[0]["size"])
            if first[0]["layout"] == "cube"
            else cube_size(int(first[0]["size"]))
        )
        if len(indices) > base.bit_length():
            skipped.append(
                {
                    "what": "cubemap chain (ktx2/dds)",
                    "why": f"{len(indices)} roughness levels need more mips than a {base}-texel "
                    f"cube has ({base.bit_length()})",
                }
            )
        else:
            levels, mips = [], []
            for k in indices:
                size = max(1, base >> k)
                data, source = _cube_level(
                    folder,
                    chain.get((k, "cube"), []),
                    chain.get((k, "dual-paraboloid"), []),
                    size,
                    written,
                )
                entry = (chain.get((k, "cube")) or chain[k, "dual-paraboloid"])[0]
                levels.append(data)
                mips.append(
                    {
                        "mip": k,
                        "size": size,
                        "level": k,
                        "roughness": entry["roughness"],
                        "source": source,
                    }
                )
            full = _mip_chain(levels)
            last = mips[-1]
            for k in range(len(levels), len(full)):
                mips.append(
                    {
                        "mip": k,
                        "size": int(full[k].shape[1]),
                        "level": None,
                        "roughness": last["roughness"],
                        "source": f"mip {k - 1} averaged 2x2 (completes the chain)",
                    }
                )
            lobe = first[0]["lobe"]
            entries += _write_cubes(
                folder,
                f"chain_{lobe}_cube",
                full,
                settings,
                {
                    "content": "chain",
                    "lobe": lobe,
                    "mips": mips,
                    "lod": "mip k < levels holds roughness r_k; lod is piecewise linear in r",
                },
                stream,
            )
    irradiance = _group(files, "irradiance")
    if irradiance:
        cube_entries = irradiance.get((0, "cube"), [])
        dp_entries = irradiance.get((0, "dual-paraboloid"), [])
        from satbake.cube import cube_size

        size = (
            int(cube_entries[0]["size"]) if cube_entries else cube_size(int(dp_entries[0]["size"]))
        )
        data, source = _cube_level(folder, cube_entries, dp_entries, size, written)
        full = _mip_chain([data])
        mips = [{"mip": 0, "size": size, "source": source}] + [
            {"mip": k, "size": int(full[k].shape[1]), "source": f"mip {k - 1} averaged 2x2"}
            for k in range(1, len(full))
        ]
        entries += _write_cubes(
            folder,
            "irradiance_cube",
            full,
            settings,
            {"content": "irradiance", "units": "E/pi (albedo-1 radiance)", "mips": mips},
        )
    return entries


def lut_cache_dir() -> Path:
    """Where computed BRDF LUTs are kept: ``$SATBAKE_LUT_CACHE``, else the user cache folder."""
    env = os.environ.get("SATBAKE_LUT_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "satbake" / "brdf_lut"


def cached_brdf_lut(size: int, samples: int, variant: str) -> tuple[np.ndarray, bool]:
    """:func:`satbake.brdf_lut.brdf_lut` ``[size, size, 2]``, computed once per parameter set and
    kept in :func:`lut_cache_dir` (the LUT depends on nothing else).  Returns (lut, from cache)."""
    from satbake import __version__
    from satbake.brdf_lut import brdf_lut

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
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as handle:
            np.save(handle, lut)
        os.replace(tmp, path)
    except OSError:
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


def _brdf_outputs(folder: Path, settings: Any) -> tuple[list[dict[str, Any]], bool]:
    from satbake.brdf_lut import write_brdf_lut
    from satbake.manifest import file_entry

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
    folder: Path, settings: Any, files: list[dict[str, Any]], written: Written
) -> list[dict[str, Any]]:
    from satbake.diffuse import lookup
    from satbake.manifest import file_entry
    from satbake.previews import contact_sheet, cube_lookup, latlong, write_image, write_latlong

    sources: list[tuple[str, str, Any]] = []  # (label, stem, lookup)
    for role, group in (
        ("chain", _group(files, "chain")),
        ("irradiance", _group(files, "irradiance")),
    ):
        for k in sorted({k for k, _ in group}):
            dp, cubes = group.get((k, "dual-paraboloid")), group.get((k, "cube"))
            if dp:
                faces = _read_faces(folder, dp, pb.FACE_NAMES, written).astype(np.float64)
                pad = int(dp[0]["padding"])
                fn = (lambda f, p: lambda d: lookup(f, p, d))(faces, pad)
                entry = dp[0]
            elif cubes:
                from satbake.cube import CUBE_FACE_NAMES

                fn = cube_lookup(_read_faces(folder, cubes, CUBE_FACE_NAMES, written))
                entry = cubes[0]
            else:
                continue
            if role == "chain":
                label = f"{entry['lobe']} r={float(entry['roughness']):.2f}"
                stem = f"preview_chain_{entry['lobe']}_{k:02d}"
            else:
                label, stem = "irradiance E/pi", "preview_irradiance"
            sources.append((label, stem, (fn, entry["path"])))
    if not sources:
        return []
    entries = []
    tiles = []
    ext = settings.preview_format
    for label, stem, (fn, source) in sources:
        image = latlong(fn, PREVIEW_HEIGHT)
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


def write_engine_outputs(
    folder: str | Path,
    settings: Any,
    files: list[dict[str, Any]],
    written: Written | None = None,
    stream: Any = None,
) -> tuple[list[dict[str, Any]], dict[str, float], list[dict[str, Any]], dict[str, Any]]:
    """KTX2 / DDS cube maps, the BRDF LUT and previews into the staging ``folder``.

    Reads the chain / irradiance EXRs the bake has just written (``files`` are their manifest
    entries), or their arrays from ``written`` (file name -> part -> array) where the bake
    handed them over.  ``stream``: the chain's KTX2 as the chain stage began it
    (:func:`open_chain_stream`), finished here if its file is written (its opener aborts it
    otherwise).  Returns (manifest entries, timings, skipped, extra manifest
    information).
    """
    written = written or {}
    folder = Path(folder)
    outputs = set(settings.outputs)
    entries: list[dict[str, Any]] = []
    timings: dict[str, float] = {}
    skipped: list[dict[str, Any]] = []
    extra: dict[str, Any] = {}
    if {"ktx2", "dds"} & set(settings.formats):
        t0 = time.perf_counter()
        entries += _cube_outputs(folder, settings, files, skipped, written, stream)
        timings["cubemaps"] = time.perf_counter() - t0
    if "brdf_lut" in outputs:
        t0 = time.perf_counter()
        lut_entries, cached = _brdf_outputs(folder, settings)
        entries += lut_entries
        extra["brdf_lut"] = {"cached": cached, "cache": str(lut_cache_dir())}
        timings["brdf_lut"] = time.perf_counter() - t0
    if "preview" in outputs:
        t0 = time.perf_counter()
        entries += _preview_outputs(folder, settings, files, written)
        timings["preview"] = time.perf_counter() - t0
    return entries, timings, skipped, extra
