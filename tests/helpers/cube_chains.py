"""Synthetic cube-map mip chains for the cube-map writer tests, and what a reader must return.

A chain is a list of levels ``[6, S, S, 3]`` (GL face order and addressing), level k of size
``max(1, SIZE >> k)``.  ``tests/refs/make_libktx_refs.py`` writes the libktx reference files from
the same chains, so changing :func:`cube_chain` means regenerating them.
"""

from __future__ import annotations

import numpy as np

from satbake.geometry import projections

SIZE = 16
VARIANTS = [("half", None), ("half", "zstd"), ("float", None), ("float", "zstd")]


def cube_chain(rng: np.random.Generator, size: int = SIZE, levels: int | None = None) -> list:
    """A mip chain of HDR noise spanning 1e-3 .. 1e3 (so half rounding is exercised)."""
    count = size.bit_length() if levels is None else levels
    return [
        np.exp(rng.uniform(-7.0, 7.0, (6, max(1, size >> k), max(1, size >> k), 3))).astype(
            np.float32
        )
        for k in range(count)
    ]


def direction_faces(size: int) -> np.ndarray:
    """Faces whose texels hold their own centre direction + 2 (positive), GL addressing."""
    i = np.arange(size) + 0.5
    x, y = np.meshgrid(i, i)
    dirs = projections.cube_to_dir(np.arange(6)[:, None, None], x, y, size)
    return (dirs + 2.0).astype(np.float32)


def expected(level: np.ndarray, pixel_type: str) -> np.ndarray:
    """What a reader must return: RGBA with alpha 1, rounded to half if written as half."""
    rgba = np.ones((*level.shape[:3], 4), dtype=np.float32)
    rgba[..., :3] = level
    return rgba.astype(np.float16).astype(np.float32) if pixel_type == "half" else rgba
