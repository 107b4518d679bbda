"""Synthetic face images for table and filter tests (seeded, float32 [M, M, C])."""

from __future__ import annotations

import numpy as np


def lognormal(rng: np.random.Generator, size: int, channels: int = 3) -> np.ndarray:
    """Correlation-free log-normal 'sky': median 1, a few decades of range."""
    return rng.lognormal(0.0, 1.0, (size, size, channels)).astype(np.float32)


def sun(size: int, peak: float = 1e6, channels: int = 3) -> np.ndarray:
    """A 3x3 sun of ``peak`` on a dark (1e-2) background: the paper encoding's worst case."""
    img = np.full((size, size, channels), 1e-2, dtype=np.float32)
    c = size // 3
    img[c - 1 : c + 2, c - 1 : c + 2] = peak
    return img


def constant(size: int, value: float = 0.75, channels: int = 3) -> np.ndarray:
    return np.full((size, size, channels), value, dtype=np.float32)


def checkerboard(size: int, high: float = 1e4, channels: int = 3) -> np.ndarray:
    """Alternating 0 and ``high`` texels: the largest neighbour differences possible."""
    j, i = np.mgrid[0:size, 0:size]
    board = np.where((i + j) % 2 == 0, 0.0, high).astype(np.float32)
    return np.repeat(board[..., None], channels, axis=-1)


def adversarial(rng: np.random.Generator, size: int) -> dict[str, np.ndarray]:
    return {
        "lognormal": lognormal(rng, size),
        "sun": sun(size),
        "constant": constant(size),
        "checkerboard": checkerboard(size),
    }
