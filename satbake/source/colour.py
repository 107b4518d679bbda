"""Chromaticities -> RGB conversion matrices, in float64 (``docs/probes.md`` section 5).

A set of chromaticities is the CIE xy of the red, green and blue primaries and of the white,
``(rx, ry, gx, gy, bx, by, wx, wy)``, as in OpenEXR's ``chromaticities`` attribute and the
Radiance ``PRIMARIES=`` header line.  :func:`rgb_to_xyz` is OpenEXR's definition of what such a
set means (``Imf::RGBtoXYZ`` with Y = 1): RGB (1, 1, 1) is the white with luminance 1, and each
primary is the XYZ direction (x, y, 1 - x - y) scaled so that the three add up to that white.
:func:`conversion_matrix` takes RGB of one set to RGB of another, adapting the source white to the
target white with the Bradford transform (a von Kries scaling in the Bradford cone space, the
adaptation OCIO's built-in colour spaces use).  Nothing here depends on OCIO; satbake's probe
reader applies the matrices through an OCIO ``MatrixTransform``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "ACES_AP0",
    "ACES_AP1",
    "ADOBE_RGB",
    "BRADFORD",
    "P3_D65",
    "REC709",
    "REC2020",
    "Chromaticities",
    "bradford",
    "check_chromaticities",
    "conversion_matrix",
    "rgb_to_xyz",
    "white_xyz",
]

Chromaticities = tuple[float, float, float, float, float, float, float, float]

REC709: Chromaticities = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)  # = sRGB, D65
ACES_AP0: Chromaticities = (0.7347, 0.2653, 0.0, 1.0, 0.0001, -0.077, 0.32168, 0.33767)
ACES_AP1: Chromaticities = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)
P3_D65: Chromaticities = (0.680, 0.320, 0.265, 0.690, 0.150, 0.060, 0.3127, 0.3290)
REC2020: Chromaticities = (0.708, 0.292, 0.170, 0.797, 0.131, 0.046, 0.3127, 0.3290)
ADOBE_RGB: Chromaticities = (0.64, 0.33, 0.21, 0.71, 0.15, 0.06, 0.3127, 0.3290)

# XYZ -> Bradford cone response (Lam 1985; the matrix of ICC.1 Annex E and of OCIO).
BRADFORD = np.array(
    [
        [0.8951, 0.2664, -0.1614],
        [-0.7502, 1.7135, 0.0367],
        [0.0389, -0.0685, 1.0296],
    ]
)

# Twice the signed area of the primaries' xy triangle below which they count as collinear: real
# gamuts have 0.1-0.6, and float32 rounding of an exactly collinear set leaves about 1e-8.
_MIN_AREA = 1e-6


def check_chromaticities(chroma: Sequence[float]) -> str | None:
    """Why ``chroma`` is not a usable set (a short phrase), or None when it is.

    Usable: eight finite numbers, primaries not collinear (a triangle of positive area), a white
    with y > 0 strictly inside that triangle (otherwise one primary gets a zero or negative
    luminance and RGB (1, 1, 1) is not the white).
    """
    values = [float(c) for c in chroma]
    if len(values) != 8:
        return f"{len(values)} values, not 8 (rx ry gx gy bx by wx wy)"
    if not all(math.isfinite(c) for c in values):
        return "non-finite values"
    (rx, ry), (gx, gy), (bx, by), (wx, wy) = zip(values[::2], values[1::2], strict=True)
    area = (gx - rx) * (by - ry) - (bx - rx) * (gy - ry)
    if abs(area) <= _MIN_AREA:
        return "collinear primaries (their xy triangle has no area)"
    if wy <= 0.0:
        return f"white y = {wy:g} is not positive"
    # barycentric coordinates of the white in the triangle: all positive inside it
    weights = (
        ((gx - wx) * (by - wy) - (bx - wx) * (gy - wy)) / area,
        ((bx - wx) * (ry - wy) - (rx - wx) * (by - wy)) / area,
        ((rx - wx) * (gy - wy) - (gx - wx) * (ry - wy)) / area,
    )
    if min(weights) <= 0.0:
        return "white point outside the primaries' triangle"
    return None


def white_xyz(chroma: Sequence[float]) -> np.ndarray:
    """XYZ of the white of ``chroma`` with Y = 1, float64 ``[3]``."""
    wx, wy = float(chroma[6]), float(chroma[7])
    return np.array([wx / wy, 1.0, (1.0 - wx - wy) / wy])


def rgb_to_xyz(chroma: Sequence[float]) -> np.ndarray:
    """OpenEXR's RGB -> XYZ matrix (column vectors: XYZ = M @ RGB) for ``chroma``, float64.

    Column k is primary k's (x, y, 1 - x - y) times the scale S_k that makes the columns sum to
    the white's XYZ (Y = 1): OpenEXR's ``RGBtoXYZ(chroma, 1)`` computed in float64.  Raises
    ValueError with :func:`check_chromaticities`'s reason for an unusable set.
    """
    problem = check_chromaticities(chroma)
    if problem:
        raise ValueError(problem)
    xy = np.asarray(chroma, dtype=np.float64).reshape(4, 2)
    primaries = np.stack([xy[:3, 0], xy[:3, 1], 1.0 - xy[:3, 0] - xy[:3, 1]])  # columns
    scale = np.linalg.solve(primaries, white_xyz(chroma))
    return primaries * scale


def bradford(source_white: np.ndarray, target_white: np.ndarray) -> np.ndarray:
    """XYZ -> XYZ Bradford adaptation taking ``source_white`` to ``target_white`` (XYZ)."""
    if np.array_equal(source_white, target_white):
        return np.eye(3)
    gain = (BRADFORD @ target_white) / (BRADFORD @ source_white)
    return np.linalg.solve(BRADFORD, gain[:, None] * BRADFORD)


def conversion_matrix(source: Sequence[float], target: Sequence[float]) -> np.ndarray:
    """RGB of chromaticities ``source`` -> RGB of ``target``, Bradford-adapted, float64 3 x 3.

    ``target_rgb = M @ source_rgb``; M = XYZ->target . Bradford(source white -> target white) .
    source->XYZ.  The source white maps to RGB (1, 1, 1) of the target.
    """
    to_xyz = rgb_to_xyz(source)
    from_xyz = rgb_to_xyz(target)
    adapted = bradford(white_xyz(source), white_xyz(target)) @ to_xyz
    matrix: np.ndarray = np.linalg.solve(from_xyz, adapted)
    return matrix
