"""Output files: OpenEXR faces and tables, ``manifest.json``, and atomic output folders.

Nothing is ever half-written: a bake writes into a hidden staging folder beside its destination
and renames it into place when every file is complete (:func:`staged_directory`).

EXR layout (``docs/outputs.md``): one file per role, one part per face, named ``front`` and
``back``.  Float data is an interleaved ``R, G, B`` part (float32, or half for faces on request);
``wrap`` tables store each channel as uint32 limbs ``R.w0 .. R.w{L-1}`` (little-endian: ``w0`` is
the least significant word).  Every part carries ``satbake:*`` string attributes that repeat what
the manifest says about it.  Row 0 of every array is the first scanline.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from satbake.errors import OutputError
from satbake.staging import new_staging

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
    import OpenEXR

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
    import OpenEXR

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


def write_json(path: Path, data: Any) -> None:
    """Write JSON (sorted keys, indent 2, final newline) to a temporary name, then rename it."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from exc


@contextmanager
def staged_directory(destination: Path) -> Iterator[Path]:
    """Yield a fresh staging folder; on success it atomically becomes ``destination``.

    An existing ``destination`` is replaced only once the new one is complete.  On any error the
    staging folder is removed, ``destination`` is left as it was (absent stays absent), and folders
    this call created are removed again if they are empty.  The staging folder is locked while it
    exists (:func:`satbake.staging.sweep_staging` removes those a killed process left).
    """
    destination = Path(destination)
    parent = destination.parent
    created = [p for p in (parent, *parent.parents) if not p.exists()]
    try:
        parent.mkdir(parents=True, exist_ok=True)
        staging, lock = new_staging(destination, parent)
    except OSError as exc:
        raise OutputError(f"{parent}: cannot create output folder: {exc.strerror or exc}") from exc
    try:
        yield staging
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(staging, 0o777 & ~umask)  # mkdtemp makes it 0700; the result is an ordinary folder
        if destination.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{destination.name}.", suffix=".old", dir=parent))
            os.replace(destination, old / "previous")
            os.replace(staging, destination)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, destination)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in created:  # leave no output folder behind that this bake created
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    finally:
        os.close(lock)
