"""Previews for people: lat-long images (``.hdr`` / ``.exr``) and a tone-mapped PNG contact sheet.

* :func:`latlong` samples any ``lookup(dirs) -> radiance`` source (a probe, a pre-filtered chain
  level, an irradiance function) at the pixel centres of a ``2H x H`` equirect image laid out as in
  ``conventions.md`` section 2 (row 0 looks up, the centre column looks down -Z, +X to its right).
  :func:`cube_lookup` makes such a source from GL cube faces ``[6, S, S, 3]``.
* :func:`write_latlong` writes it as Radiance RGBE (``.hdr``, via OpenImageIO) or OpenEXR
  (``.exr``, float32 R, G, B).
* :func:`tonemap` maps linear radiance to display sRGB: ``x = 2^exposure L``, then the ACES filmic
  curve fit of Narkowicz (2015) ``x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14)`` or Reinhard
  ``x / (1 + x)``, per channel, clipped to [0, 1], then the sRGB OETF (IEC 61966-2-1:
  ``12.92 x`` below 0.0031308, else ``1.055 x^(1/2.4) - 0.055``).
* :func:`contact_sheet` tiles several images (cube faces as a horizontal cross, chain levels,
  irradiance, lat-longs), each scaled to one tile height by nearest-neighbour, with optional
  labels, into one 8-bit sRGB image; :func:`write_contact_sheet` writes it as PNG.

Every file is written to a hidden temporary name beside the destination and renamed into place;
failures raise :class:`~satbake.errors.OutputError` naming the file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from satbake.errors import OutputError
from satbake.formats.atomic import atomic_path
from satbake.geometry import projections as proj
from satbake.settings import PREVIEW_FORMATS

Lookup = Callable[[np.ndarray], np.ndarray]
TONEMAPS = ("aces", "reinhard")
IMAGE_PIXEL_TYPES = ("float", "half", "uint16", "uint8")  # OpenImageIO type names
_LABEL_HEIGHT = 18  # pixels of the caption strip under each labelled tile


def write_image(
    path: str | Path,
    pixels: np.ndarray,
    pixel_type: str,
    channels: Sequence[str] | None = None,
) -> None:
    """Write ``pixels [H, W, C]`` with OpenImageIO (format from the suffix), atomically.

    ``pixel_type``: "float", "half", "uint16" or "uint8" (integer pixels are stored as given).
    ``channels`` names the channels (default R, G, B[, A]); EXR files are ZIP-compressed.
    """
    if pixel_type not in IMAGE_PIXEL_TYPES:
        raise ValueError(f"pixel type {pixel_type!r}: choose one of {', '.join(IMAGE_PIXEL_TYPES)}")
    path = Path(path)
    data = np.ascontiguousarray(pixels)
    height, width, count = data.shape
    spec = oiio.ImageSpec(width, height, count, pixel_type)
    if channels is not None:
        spec.channelnames = tuple(channels)
    if path.suffix.lower() == ".exr":
        spec.attribute("compression", "zip")
    spec.attribute("DateTime", "")  # no write time: the same pixels give the same bytes
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(path))  # the plugin is chosen by the real name
        if out is None:
            raise OutputError(f"{path}: cannot write: {oiio.geterror()}")
        ok = out.open(str(tmp), spec) and out.write_image(data)
        error = out.geterror()
        out.close()
        if not ok:
            raise OutputError(f"{path}: cannot write: {error}")


def cube_lookup(faces: np.ndarray) -> Lookup:
    """A ``lookup(dirs)`` over GL cube faces ``[6, S, S, 3]``: bilinear within each face.

    Samples clamp at face edges (half a texel from a seam the two faces are not blended), which is
    fine for a preview.
    """
    table = np.asarray(faces, dtype=np.float64)
    size = table.shape[1]

    def lookup(dirs: np.ndarray) -> np.ndarray:
        face, x, y = proj.dir_to_cube(dirs, size)
        x = np.clip(x - 0.5, 0.0, size - 1.0)
        y = np.clip(y - 0.5, 0.0, size - 1.0)
        x0 = np.minimum(x.astype(np.intp), max(size - 2, 0))
        y0 = np.minimum(y.astype(np.intp), max(size - 2, 0))
        fx, fy = (x - x0)[..., None], (y - y0)[..., None]
        x1, y1 = np.minimum(x0 + 1, size - 1), np.minimum(y0 + 1, size - 1)
        top = table[face, y0, x0] * (1.0 - fx) + table[face, y0, x1] * fx
        bottom = table[face, y1, x0] * (1.0 - fx) + table[face, y1, x1] * fx
        return top * (1.0 - fy) + bottom * fy

    return lookup


def latlong(lookup: Lookup, height: int) -> np.ndarray:
    """Equirect image ``[height, 2 height, 3]`` float32 of ``lookup`` at the pixel centres."""
    width = 2 * height
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    dirs = proj.equirect_to_dir(x, y, width, height)
    return np.asarray(lookup(dirs.reshape(-1, 3)), dtype=np.float32).reshape(height, width, 3)


def write_latlong(path: str | Path, image: np.ndarray) -> None:
    """Write a lat-long ``[H, W, 3]`` as ``.hdr`` (RGBE) or ``.exr`` (float32), atomically."""
    suffix = Path(path).suffix.lower()
    if suffix.lstrip(".") not in PREVIEW_FORMATS:
        raise ValueError(f"{path}: a lat-long preview is written as .hdr or .exr")
    write_image(path, np.asarray(image, dtype=np.float32), "float")


def tonemap(image: np.ndarray, exposure: float = 0.0, operator: str = "aces") -> np.ndarray:
    """Linear radiance -> display-referred sRGB values in [0, 1], float64 (module docstring)."""
    if operator not in TONEMAPS:
        raise ValueError(f"tone map {operator!r}: choose one of {', '.join(TONEMAPS)}")
    x = np.maximum(np.asarray(image, dtype=np.float64), 0.0) * 2.0**exposure
    if operator == "aces":
        mapped = x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)
    else:
        mapped = x / (1.0 + x)
    mapped = np.clip(mapped, 0.0, 1.0)
    low = mapped <= 0.0031308
    encoded = np.empty_like(mapped)
    encoded[low] = 12.92 * mapped[low]
    encoded[~low] = 1.055 * mapped[~low] ** (1.0 / 2.4) - 0.055
    return encoded


def cube_cross(faces: np.ndarray) -> np.ndarray:
    """GL faces ``[6, S, S, 3]`` as a horizontal cross ``[3 S, 4 S, 3]`` (unused tiles black)."""
    return proj.faces_to_layout(np.asarray(faces), "cross-h")


def _resize_nearest(image: np.ndarray, height: int) -> np.ndarray:
    width = max(1, round(image.shape[1] * height / image.shape[0]))
    rows = (np.arange(height) * image.shape[0]) // height
    cols = (np.arange(width) * image.shape[1]) // width
    return image[rows[:, None], cols[None, :]]


def _label(text: str, width: int) -> np.ndarray:
    """A white-on-black caption strip ``[_LABEL_HEIGHT, width, 3]`` float (OIIO's Droid Sans)."""
    strip = oiio.ImageBuf(oiio.ImageSpec(width, _LABEL_HEIGHT, 3, "float"))
    oiio.ImageBufAlgo.render_text(strip, 3, _LABEL_HEIGHT - 5, text, 13, "", (1.0, 1.0, 1.0))
    return np.asarray(strip.get_pixels("float"), dtype=np.float64).reshape(_LABEL_HEIGHT, width, 3)


def contact_sheet(
    tiles: Sequence[tuple[str | None, np.ndarray]],
    tile_height: int = 128,
    columns: int = 4,
    exposure: float = 0.0,
    operator: str = "aces",
    gap: int = 4,
) -> np.ndarray:
    """Tone-mapped sheet ``[H, W, 3]`` uint8 (sRGB) of ``(label, linear image [h, w, 3])`` tiles.

    Tiles are scaled to ``tile_height`` (nearest neighbour, aspect kept) and laid out row-major
    in ``columns`` columns on a dark grey background; a tile whose label is not None gets a
    caption strip under it.  Every tile uses the same ``exposure`` and ``operator``.
    """
    if not tiles:
        raise ValueError("a contact sheet needs at least one image")
    labelled = any(label is not None for label, _ in tiles)
    cells = []
    for label, image in tiles:
        cell = tonemap(
            _resize_nearest(np.asarray(image, dtype=np.float64), tile_height), exposure, operator
        )
        if labelled:
            caption = _label(label, cell.shape[1]) if label is not None else None
            if caption is None:
                caption = np.zeros((_LABEL_HEIGHT, cell.shape[1], 3))
            cell = np.concatenate([cell, caption], axis=0)
        cells.append(cell)
    columns = max(1, min(columns, len(cells)))
    rows = [cells[i : i + columns] for i in range(0, len(cells), columns)]
    cell_height = cells[0].shape[0]
    widths = [max(c[k].shape[1] for c in rows if k < len(c)) for k in range(columns)]
    sheet = np.full(
        (gap + len(rows) * (cell_height + gap), gap + sum(widths) + gap * columns, 3), 0.15
    )
    for r, row in enumerate(rows):
        top = gap + r * (cell_height + gap)
        left = gap
        for k, cell in enumerate(row):
            sheet[top : top + cell_height, left : left + cell.shape[1]] = cell
            left += widths[k] + gap
    return np.round(sheet * 255.0).astype(np.uint8)


def write_contact_sheet(
    path: str | Path,
    tiles: Sequence[tuple[str | None, np.ndarray]],
    tile_height: int = 128,
    columns: int = 4,
    exposure: float = 0.0,
    operator: str = "aces",
) -> None:
    """Write :func:`contact_sheet` of ``tiles`` as an 8-bit sRGB PNG, atomically."""
    if Path(path).suffix.lower() != ".png":
        raise ValueError(f"{path}: a contact sheet is written as .png")
    sheet = contact_sheet(tiles, tile_height, columns, exposure, operator)
    write_image(path, sheet, "uint8")
