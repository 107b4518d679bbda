"""Equirect probes from arrays, for the chain, diffuse and verify tests.

:class:`SyntheticProbe` has the interface ``to_dual_paraboloid`` and ``groundtruth.source_texels``
use (``projection``, ``rotate_deg``, ``flip_x``, ``texel_angle``, ``lookup``) without a file or a
:class:`~satbake.source.probe.Probe`; the probes here are small (32-64 rows) so the tests stay fast.
"""

from __future__ import annotations

import math

import numpy as np

from satbake.check import groundtruth as gt
from satbake.geometry import projections as proj
from satbake.source.faces import Faces, to_dual_paraboloid


class SyntheticProbe:
    """An equirect probe from an array: bilinear lookup (wrap in x, clamp in y), +Y up."""

    projection = "equirect"
    rotate_deg = 0.0
    flip_x = False

    def __init__(self, pixels: np.ndarray) -> None:
        self.pixels = np.ascontiguousarray(pixels, dtype=np.float32)

    @property
    def texel_angle(self) -> float:
        return math.pi / self.pixels.shape[0]

    def lookup(self, dirs: np.ndarray) -> np.ndarray:
        h, w = self.pixels.shape[:2]
        x, y = proj.dir_to_equirect(dirs, w, h)
        x, y = x - 0.5, np.clip(y - 0.5, 0.0, h - 1.0)
        x0, y0 = np.floor(x).astype(np.int64), np.minimum(np.floor(y).astype(np.int64), h - 2)
        fx, fy = (x - x0)[..., None], (y - y0)[..., None]
        x0 %= w
        x1 = (x0 + 1) % w
        p = self.pixels.astype(np.float64)
        top = p[y0, x0] * (1 - fx) + p[y0, x1] * fx
        bottom = p[y0 + 1, x0] * (1 - fx) + p[y0 + 1, x1] * fx
        return np.asarray(top * (1 - fy) + bottom * fy)


def equirect_dirs(height: int) -> np.ndarray:
    dirs, _ = gt.equirect_texels(height, 2 * height)
    return dirs.reshape(height, 2 * height, 3)


def sky_probe(height: int = 64, sun: float = 2000.0, seed: int = 7) -> SyntheticProbe:
    """A smooth sky (bright above, dark ground), some texture, and a 1-texel sun at 30 deg up."""
    d = equirect_dirs(height)
    rng = np.random.default_rng(seed)
    base = 0.2 + 1.5 * np.clip(d[..., 1], 0, 1) + 0.3 * d[..., 0] ** 2
    texture = np.exp(0.4 * rng.standard_normal(d.shape[:2]))
    img = np.stack([base * texture, base * texture * 0.9, base * 0.8], axis=-1)
    j, i = height // 3, height // 2
    img[j, i] = sun
    return SyntheticProbe(img)


def constant_probe(value: float = 0.75, height: int = 32) -> SyntheticProbe:
    return SyntheticProbe(np.full((height, 2 * height, 3), value))


def faces_of(probe: SyntheticProbe, size: int = 64, padding: int = 10) -> Faces:
    return to_dual_paraboloid(probe, size, padding, supersample=2)
