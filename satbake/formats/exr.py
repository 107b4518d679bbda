"""OpenEXR faces and tables: writing (on a background thread) and reading back.

EXR files are written into a bake's staging folder
(:func:`satbake.formats.atomic.staged_directory`), so none is ever seen half-written.

EXR layout (``docs/outputs.md``): one file per role, one part per face, named ``front`` and
``back``.  Float data is an interleaved ``R, G, B`` part (float32, or half for faces on request);
``wrap`` tables store each channel as uint32 limbs ``R.w0 .. R.w{L-1}`` (little-endian: ``w0`` is
the least significant word).  Every part carries ``satbake:*`` string attributes that repeat what
the manifest says about it.  Row 0 of every array is the first scanline.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from satbake.errors import OutputError

CHANNELS = ("R", "G", "B")
_COMPRESSION = {
    "none": "NO_COMPRESSION",
    "zip": "ZIP_COMPRESSION",
    "zips": "ZIPS_COMPRESSION",
    "piz": "PIZ_COMPRESSION",
    "rle": "RLE_COMPRESSION",
    "b44": "B44_COMPRESSION",
    "dwaa": "DWAA_COMPRESSION",
    "dwab": "DWAB_COMPRESSION",
    "pxr24": "PXR24_COMPRESSION",
    "zstd": "ZSTD_COMPRESSION",
}


def _channels(data: np.ndarray) -> dict[str, np.ndarray]:
    """EXR channel dict for ``[H, W, 3]`` float or ``[H, W, 3, L]`` uint32 limb arrays."""
    if data.dtype == np.uint32:
        return {
            f"{name}.w{k}": np.ascontiguousarray(data[:, :, c, k])
            for c, name in enumerate(CHANNELS)
            for k in range(data.shape[3])
        }
    return {"RGB": np.ascontiguousarray(data)}


@contextmanager
def background_writes() -> Iterator[Callable[..., None]]:
    """``write(fn, *args)``: run ``fn(*args)`` (a file write) on one background thread, in order.

    OpenEXR's encoder releases the GIL, so compressing one level overlaps computing the next.
    Leaving the block waits for every write; the first that failed is then raised.  The arrays
    handed over must not be modified afterwards.
    """
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="satbake-write")
    futures: list[Future[Any]] = []

    def write(fn: Callable[..., Any], *args: Any) -> None:
        futures.append(pool.submit(fn, *args))

    try:
        yield write
    finally:
        pool.shutdown(wait=True)
    for future in futures:
        future.result()


def write_exr(
    path: Path,
    parts: Sequence[tuple[str, np.ndarray, Mapping[str, Any]]],
    compression: str = "zip",
) -> None:
    """Write a multi-part (or single-part) scanline EXR: ``(part name, array, attributes)``.

    Attribute values are stored as strings (JSON for non-strings) under ``satbake:<key>``.
    """
    import OpenEXR  # lazy: importing it takes ~0.15 s, paid only where EXRs are written or read

    exr_parts = []
    for name, data, attributes in parts:
        header: dict[str, Any] = {
            "compression": getattr(OpenEXR, _COMPRESSION[compression]),
            "type": OpenEXR.scanlineimage,
        }
        for key, value in attributes.items():
            header[f"satbake:{key}"] = value if isinstance(value, str) else json.dumps(value)
        exr_parts.append(OpenEXR.Part(header, _channels(data), name=name))
    try:
        OpenEXR.File(exr_parts).write(str(path))
    except Exception as exc:  # OpenEXR raises plain RuntimeError/OSError with the OS reason
        raise OutputError(f"{path}: cannot write EXR: {exc}") from exc


def read_exr_parts(path: Path) -> dict[str, tuple[np.ndarray, dict[str, Any]]]:
    """Read back what :func:`write_exr` wrote: part name -> (array, satbake attributes)."""
    import OpenEXR  # lazy: importing it takes ~0.15 s, paid only where EXRs are written or read

    out: dict[str, tuple[np.ndarray, dict[str, Any]]] = {}
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        for index, part in enumerate(exr.parts):
            channels = {k: v.pixels for k, v in part.channels.items()}
            if "R" in channels and "R.w0" not in channels:
                data = np.stack([channels[c] for c in CHANNELS], axis=-1)
            else:
                limbs = sum(1 for k in channels if k.startswith("R.w"))
                data = np.stack(
                    [np.stack([channels[f"{c}.w{k}"] for k in range(limbs)], -1) for c in CHANNELS],
                    axis=2,
                )
            attributes = {
                k.split(":", 1)[1]: v for k, v in part.header.items() if k.startswith("satbake:")
            }
            out[part.name() or str(index)] = (data, attributes)
    return out
