"""Adversarial probes for the accuracy of the chains and the irradiance (issue #16, item 5).

Each generator returns an equirect image ``[H, W, 3]`` float32 (default 256 x 128, so the
tests that bake them stay fast) built from seeded randomness only; :func:`write_hard_probes`
writes them as EXR files (``tests/check/test_direction_accuracy.py``,
``bench/direction_accuracy.py``).  Lights are drawn as discs of pixels whose centre direction is
within the disc's angular radius of its axis (at 256 x 128 a pixel is 1.4 degrees wide), so a
"small" disc covers one to a few pixels.  Each docstring says what the probe stresses.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from satbake.check import groundtruth as gt
from tests.helpers.probes import write_image

__all__ = ["HARD_PROBES", "write_hard_probes"]

WIDTH, HEIGHT = 256, 128
FLOOR = 1e-3


def _dirs(width: int, height: int) -> np.ndarray:
    dirs, _ = gt.equirect_texels(height, width)
    return dirs.reshape(height, width, 3)


def _unit(v: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    return np.asarray(a / np.linalg.norm(a))


def _elevated(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Direction at ``elevation`` above the horizon (y = 0), ``azimuth`` from -Z towards +X."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(e) * np.sin(a), np.sin(e), -np.cos(e) * np.cos(a)])


def _disc(
    image: np.ndarray, dirs: np.ndarray, axis: np.ndarray, radius_deg: float, value: float
) -> None:
    """Set the pixels within ``radius_deg`` of ``axis`` to ``value`` (at least the nearest one)."""
    cos = dirs @ axis
    inside = cos >= np.cos(np.radians(radius_deg))
    if not inside.any():
        inside = cos == cos.max()
    image[inside] = value


def _sky(dirs: np.ndarray) -> np.ndarray:
    """A plain sky: 0.3 .. 1 above the horizon, brighter upwards, a 0.05 ground; colour."""
    y = dirs[..., 1]
    base = np.where(y > 0.0, 0.3 + 0.7 * y, 0.05)
    return np.stack([base * 0.8, base * 0.9, base], axis=-1)


def discs(width: int = WIDTH, height: int = HEIGHT, seed: int = 1) -> np.ndarray:
    """Four small discs (radius 1.5 degrees) of 1e5, 1e6, 1e7 and 1e8 at seeded random
    directions on a 1e-3 floor: a dynamic range of 1e11, nearly all the energy in a few pixels.
    Stresses the light extraction of the chains and the dark side's relative error (the metric's
    floor), and the interpolation of a level between texels next to a light."""
    d = _dirs(width, height)
    image = np.full((height, width, 3), FLOOR)
    rng = np.random.default_rng(seed)
    for value in (1e5, 1e6, 1e7, 1e8):
        _disc(image, d, _unit(rng.standard_normal(3)), 1.5, value)
    return image.astype(np.float32)


def _sun(width: int, height: int, seed: int, elevation: float) -> np.ndarray:
    """A sun of 5e4 (radius 1 degree) at ``elevation`` degrees, seeded azimuth, over a plain sky."""
    d = _dirs(width, height)
    image = _sky(d)
    azimuth = float(np.random.default_rng(seed).uniform(-180.0, 180.0))
    _disc(image, d, _elevated(elevation, azimuth), 1.0, 5e4)
    return image.astype(np.float32)


def low_sun(width: int = WIDTH, height: int = HEIGHT, seed: int = 2) -> np.ndarray:
    """A sun of 5e4 (radius 1 degree) at 1 degree elevation over a plain sky: the issue's hard
    case.  Its light sits within one rim texel of the dual-paraboloid seam (y = 0), where both
    faces are read and blended, and the irradiance changes fastest around the horizon."""
    return _sun(width, height, seed, 1.0)


def sun_10deg(width: int = WIDTH, height: int = HEIGHT, seed: int = 3) -> np.ndarray:
    """A sun of 5e4 (radius 1 degree) at 10 degrees elevation over a plain sky: a low sun clear
    of the seam band; the irradiance's terminator crosses the front face near its rim."""
    return _sun(width, height, seed, 10.0)


def seam_lamp(width: int = WIDTH, height: int = HEIGHT, seed: int = 4) -> np.ndarray:
    """A lamp of 1e4 (radius 2 degrees) centred exactly on the horizon y = 0, the seam of the two
    dual-paraboloid faces, on a 0.05 floor: half its energy on each face, read through both
    faces' padding and the seam blend."""
    d = _dirs(width, height)
    image = np.full((height, width, 3), 0.05)
    azimuth = float(np.random.default_rng(seed).uniform(-180.0, 180.0))
    _disc(image, d, _elevated(0.0, azimuth), 2.0, 1e4)
    return image.astype(np.float32)


def cube_edge_lamp(width: int = WIDTH, height: int = HEIGHT, seed: int = 5) -> np.ndarray:
    """A lamp of 1e4 (radius 2 degrees) on the edge between the +X and -Z cube faces (x = -z,
    20 degrees up, away from a corner), on a 0.05 floor: cube levels read it through seamless
    filtering across that edge, and the cube resampling splits it between two faces.  (``seed``
    is unused: the position is the point of the probe.)"""
    del seed
    d = _dirs(width, height)
    image = np.full((height, width, 3), 0.05)
    _disc(image, d, _unit((1.0, np.tan(np.radians(20.0)) * np.sqrt(2.0), -1.0)), 2.0, 1e4)
    return image.astype(np.float32)


def thin_line(width: int = WIDTH, height: int = HEIGHT, seed: int = 6) -> np.ndarray:
    """A bright line (1e4, a 60-degree arc of a tilted great circle, one pixel wide: the pixels
    within half a pixel's height of it, a fluorescent strip) on a 0.02 floor: a light sharp
    across and long along, which no disc-shaped light model fits; seeded orientation."""
    d = _dirs(width, height)
    image = np.full((height, width, 3), 0.02)
    rng = np.random.default_rng(seed)
    normal = _unit(rng.standard_normal(3))
    centre = _unit(np.cross(normal, rng.standard_normal(3)))
    near = np.abs(d @ normal) <= np.sin(0.5 * np.pi / height)
    on_arc = d @ centre >= np.cos(np.radians(30.0))
    image[near & on_arc] = 1e4
    return image.astype(np.float32)


def hot_texel(width: int = WIDTH, height: int = HEIGHT, seed: int = 7) -> np.ndarray:
    """One texel of 1e6 at a seeded position (away from the poles' two rows) on a 0.01 floor:
    the smallest possible light, all of it in one source pixel that straddles a few face texels."""
    image = np.full((height, width, 3), 0.01)
    rng = np.random.default_rng(seed)
    image[rng.integers(2, height - 2), rng.integers(0, width)] = 1e6
    return image.astype(np.float32)


HARD_PROBES: dict[str, Callable[..., np.ndarray]] = {
    "discs": discs,
    "low_sun": low_sun,
    "sun_10deg": sun_10deg,
    "seam_lamp": seam_lamp,
    "cube_edge_lamp": cube_edge_lamp,
    "thin_line": thin_line,
    "hot_texel": hot_texel,
}
"""Name -> generator ``(width, height, seed) -> [H, W, 3]`` float32."""


def write_hard_probes(
    folder: Path, names: tuple[str, ...] | None = None, width: int = WIDTH, height: int = HEIGHT
) -> dict[str, Path]:
    """Write the hard probes (all, or ``names``) as ``folder/<name>.exr``; name -> path."""
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for name in names or tuple(HARD_PROBES):
        out[name] = write_image(folder / f"{name}.exr", HARD_PROBES[name](width, height))
    return out
