"""The split-sum BRDF LUT's files: ``.exr`` float32 (R, G) and ``.png`` 16-bit (R, G, B = 0).

The LUT itself is computed by :mod:`satbake.prefilter.brdf_lut`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from satbake.formats.previews import write_image

__all__ = ["write_brdf_lut"]


def write_brdf_lut(path: str | Path, lut: np.ndarray) -> None:
    """Write a LUT ``[H, W, 2]``: ``.exr`` float32 channels R, G; ``.png`` 16-bit RGB, B = 0.

    PNG values are ``round(65535 clip(v, 0, 1))`` (both channels lie in [0, 1]).  The file is
    written to a temporary name and renamed (OutputError naming the file on failure).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        write_image(path, np.asarray(lut, dtype=np.float32), "float", channels=("R", "G"))
    elif suffix == ".png":
        rgb = np.zeros((*lut.shape[:2], 3), dtype=np.uint16)
        rgb[..., :2] = np.round(np.clip(lut, 0.0, 1.0) * 65535.0)
        write_image(path, rgb, "uint16")
    else:
        raise ValueError(f"{path}: a BRDF LUT is written as .exr or .png")
