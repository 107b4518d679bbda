"""Synthetic probes for tests: analytic radiance sampled at pixel centres, and small file writers.

A radiance function ``f`` maps unit directions ``[..., 3]`` to RGB ``[..., 3]``; the generators
evaluate it at every pixel centre through the projection's coords -> direction map, so an image
made here and read back by :meth:`satbake.source.probe.Probe.lookup` must return ``f`` up to the
bilinear interpolation error.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from satbake.geometry import projections as proj
from satbake.source.probe import Probe, ProbeReport

Radiance = Callable[[np.ndarray], np.ndarray]


def smooth(d: np.ndarray) -> np.ndarray:
    """A smooth, positive, colourful function of direction with no symmetry left to hide bugs."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack(
        [1.5 + 0.5 * x + 0.25 * y * z, 1.0 + 0.3 * y * y - 0.2 * z, 2.0 + 0.4 * x * z], -1
    )


def one_plus_x2(d: np.ndarray) -> np.ndarray:
    """1 + x^2 in every channel: spherical mean exactly 4/3."""
    return np.repeat((1.0 + d[..., 0:1] ** 2), 3, axis=-1)


def lobe(axis: Sequence[float], power: float = 8.0) -> Radiance:
    """Bright towards ``axis``, dark (0.01) elsewhere: max(d . axis, 0) ** power + 0.01."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)

    def f(d: np.ndarray) -> np.ndarray:
        value = np.maximum(d @ a, 0.0) ** power + 0.01
        return np.repeat(value[..., None], 3, axis=-1)

    return f


def _grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates (x, y), each ``[height, width]``."""
    return np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5, indexing="xy")


def equirect_image(f: Radiance, width: int, height: int | None = None) -> np.ndarray:
    height = height or width // 2
    x, y = _grid(width, height)
    return f(proj.equirect_to_dir(x, y, width, height)).astype(np.float32)


def cube_faces(f: Radiance, size: int) -> np.ndarray:
    """GL faces ``[6, S, S, 3]``."""
    x, y = _grid(size, size)
    faces = np.arange(6)[:, None, None]
    return f(proj.cube_to_dir(faces, x[None], y[None], size)).astype(np.float32)


def disc_image(f: Radiance, size: int, projection: str) -> np.ndarray:
    """Angular map or mirror ball ``[S, S, 3]``; texels outside the disc see the rim direction."""
    x, y = _grid(size, size)
    to_dir = proj.angular_to_dir if projection == "angular" else proj.mirrorball_to_dir
    return f(to_dir(x, y, size)).astype(np.float32)


def probe_image(f: Radiance, projection: str, size: int) -> np.ndarray:
    """The file image for ``projection`` (``size`` = face size, or width for the others).

    For ``faces`` the result is the ``[6, S, S, 3]`` stack of the six files.
    """
    if projection == "equirect":
        return equirect_image(f, size)
    if projection == "faces":
        return cube_faces(f, size)
    if projection in proj.LAYOUTS:
        return proj.faces_to_layout(cube_faces(f, size), projection)
    return disc_image(f, size, projection)


def write_image(
    path: Path, pixels: np.ndarray, pixel_type: str = "float", **attributes: Any
) -> Path:
    """Write ``pixels [H, W, C]`` with OpenImageIO (format from the extension); returns path."""
    pixels = np.ascontiguousarray(pixels)
    height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, pixel_type)
    for name, value in attributes.items():
        if isinstance(value, tuple):
            spec.attribute(name, oiio.TypeDesc(f"float[{len(value)}]"), value)
        else:
            spec.attribute(name, value)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(pixels), out.geterror()
    out.close()
    return path


def write_multipart(path: Path, parts: Sequence[tuple[str, Sequence[str], np.ndarray]]) -> Path:
    """Multi-part EXR: one part per (name, channel names, pixels [H, W, C])."""
    specs = []
    for name, channels, pixels in parts:
        spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], len(channels), "float")
        spec.channelnames = tuple(channels)
        spec.attribute("name", name)
        specs.append(spec)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), specs), oiio.geterror()
    for index, (_, _, pixels) in enumerate(parts):
        if index:
            assert out.open(str(path), specs[index], "AppendSubimage"), out.geterror()
        assert out.write_image(np.ascontiguousarray(pixels, dtype=np.float32)), out.geterror()
    out.close()
    return path


def write_probe(
    folder: Path, f: Radiance, projection: str, size: int, suffix: str = ".exr", **attributes: Any
) -> Path:
    """Write a synthetic probe file (six files with a ``{face}`` pattern for ``faces``)."""
    image = probe_image(f, projection, size)
    if projection == "faces":
        pattern = folder / f"faces_{{face}}{suffix}"
        for token, face in zip(proj.FACE_TOKENS, image, strict=True):
            write_image(Path(str(pattern).replace("{face}", token)), face, **attributes)
        return pattern
    return write_image(folder / f"{projection}{suffix}", image, **attributes)


def in_memory_probe(
    pixels: np.ndarray, projection: str, rotate: float = 0.0, flip_x: bool = False
) -> Probe:
    """A Probe around ``pixels`` (already in Probe.pixels layout) without any file."""
    values = (float(pixels.min()), float(pixels.max()), float(pixels.mean()))
    report = ProbeReport(0, False, 0, None, False, *values, dynamic_range=1.0)
    return Probe(
        path=Path(f"<memory:{projection}>"),
        projection=projection,
        pixels=np.ascontiguousarray(pixels, dtype=np.float32),
        file_format="none",
        source_colorspace="Linear Rec.709 (sRGB)",
        working_space="Linear Rec.709 (sRGB)",
        ocio_config="ocio://default",
        sha256="0" * 64,
        report=report,
        rotate_deg=rotate,
        flip_x=flip_x,
    )


def random_dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniformly distributed unit vectors, float64 ``[n, 3]``."""
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def pixels_for(f: Radiance, projection: str, size: int) -> np.ndarray:
    """``Probe.pixels`` for ``f`` directly (faces for every cube layout)."""
    if projection in ("cross-h", "cross-v", "strip-h", "strip-v", "faces"):
        return cube_faces(f, size)
    return probe_image(f, projection, size)
