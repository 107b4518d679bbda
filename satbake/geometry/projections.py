"""Projection maths of the probe formats: direction <-> continuous image coordinates.

World frame (``conventions.md`` section 1): right-handed, +Y up, directions are unit float64 vectors
``[..., 3]``.  Image coordinates are continuous pixel coordinates ``(x, y)``: x runs right along a
row, y runs down the rows (row 0 is the top row, the first scanline of the file), and the pixel in
column i, row j covers ``[i, i + 1) x [j, j + 1)`` with its centre at ``(i + 1/2, j + 1/2)``.

One function pair per projection, all vectorised (any broadcastable shapes):

* equirect (``conventions.md`` section 2), W x H::

      theta = pi y / H,   phi = 2 pi (x / W - 1/2)
      d = (sin theta sin phi, cos theta, -sin theta cos phi)

  The centre column looks towards -Z, +X lies right of centre; phi = atan2(x, -z).
* cube, GL cube-map addressing (OpenGL 4.6, table 8.19): the face is the major axis of d, and
  ``s = (sc / |ma| + 1) / 2``, ``t = (tc / |ma| + 1) / 2`` with::

      face  ma   sc   tc          face  ma   sc   tc
      +X    x   -z   -y           +Z    z   +x   -y
      -X    x   +z   -y           -Z    z   -x   -y
      +Y    y   +x   +z
      -Y    y   +x   -z

  A face image of S x S pixels is stored with row 0 at t = 0 (the first row GL uploads), so
  ``x = S s`` and ``y = S t``.  Ties between axes go to x, then y, then z.
* angular map (Debevec's light-probe format), S x S: the image centre looks towards -Z, the rim
  of the inscribed disc is +Z; a point at normalised position (u, v) (u right, v up, unit disc)
  has ``r = |(u, v)| = theta / pi`` with theta the angle from -Z, and the direction's (x, y)
  points along (u, v).  It is the view from inside, not mirrored.
* mirror ball, S x S: an orthographic photograph of a mirror sphere taken from +Z looking towards
  -Z (image right = +X, up = +Y).  The disc centre reflects +Z (back to the camera), the rim -Z;
  ``r = sin(theta / 2)`` with theta the angle from +Z (an equal-area map: 4 sr per unit area).

Points outside the disc of the two disc maps map to the direction of the rim point on their ray.
Cube layouts (crosses and strips) are tables of where each face tile sits; see :data:`LAYOUTS`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

FACE_TOKENS = ("px", "nx", "py", "ny", "pz", "nz")

# Per GL face: the major-axis vector, then the vectors whose dot products with d give sc and tc.
_CUBE_BASIS = np.array(
    [
        [[1, 0, 0], [0, 0, -1], [0, -1, 0]],  # +X
        [[-1, 0, 0], [0, 0, 1], [0, -1, 0]],  # -X
        [[0, 1, 0], [1, 0, 0], [0, 0, 1]],  # +Y
        [[0, -1, 0], [1, 0, 0], [0, 0, -1]],  # -Y
        [[0, 0, 1], [1, 0, 0], [0, -1, 0]],  # +Z
        [[0, 0, -1], [-1, 0, 0], [0, -1, 0]],  # -Z
    ],
    dtype=np.float64,
)


def _split(dirs: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(dirs, dtype=np.float64)
    return d[..., 0], d[..., 1], d[..., 2]


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# --- equirect ------------------------------------------------------------------------------------


def equirect_to_dir(x: ArrayLike, y: ArrayLike, width: int, height: int) -> np.ndarray:
    """Directions ``[..., 3]`` of equirect image coordinates (conventions.md section 2)."""
    theta = np.pi * np.asarray(y, dtype=np.float64) / height
    phi = 2.0 * np.pi * (np.asarray(x, dtype=np.float64) / width - 0.5)
    sin_theta = np.sin(theta)
    return np.stack(
        np.broadcast_arrays(sin_theta * np.sin(phi), np.cos(theta), -sin_theta * np.cos(phi)),
        axis=-1,
    )


def dir_to_equirect(dirs: ArrayLike, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Equirect image coordinates ``(x, y)`` of unit directions; x in [0, W], y in [0, H].

    theta is computed as atan2(|(x, z)|, y), which equals acos(y) but keeps full precision at the
    poles.
    """
    dx, dy, dz = _split(dirs)
    theta = np.arctan2(np.hypot(dx, dz), dy)
    phi = np.arctan2(dx, -dz)
    return width * (phi / (2.0 * np.pi) + 0.5), height * theta / np.pi


# --- cube (GL cube-map addressing) -------------------------------------------------------------


def cube_to_dir(face: ArrayLike, x: ArrayLike, y: ArrayLike, size: int) -> np.ndarray:
    """Directions ``[..., 3]`` of pixel coordinates on GL cube face ``face`` (0..5 = +X..-Z).

    Valid beyond the face too (x or y outside [0, S]): the result is the direction through the
    face's plane extended, which the cube lookup uses to pad faces from their neighbours.
    """
    basis = _CUBE_BASIS[np.asarray(face)]
    sc = 2.0 * np.asarray(x, dtype=np.float64) / size - 1.0
    tc = 2.0 * np.asarray(y, dtype=np.float64) / size - 1.0
    v = basis[..., 0, :] + sc[..., None] * basis[..., 1, :] + tc[..., None] * basis[..., 2, :]
    return _normalize(v)


def _signed_axis(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(axis, sign) of unit axis vectors ``[6, 3]``."""
    axis = np.argmax(np.abs(vectors), axis=-1)
    return axis, vectors[np.arange(len(vectors)), axis]


_SC_AXIS, _SC_SIGN = _signed_axis(_CUBE_BASIS[:, 1])
_TC_AXIS, _TC_SIGN = _signed_axis(_CUBE_BASIS[:, 2])


def dir_to_cube(dirs: ArrayLike, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(face, x, y)`` of unit directions: GL face index (0..5) and pixel coordinates in [0, S]."""
    d = np.asarray(dirs, dtype=np.float64)

    def component(axis: np.ndarray) -> np.ndarray:
        return np.take_along_axis(d, axis[..., None], axis=-1)[..., 0]

    axis = np.argmax(np.abs(d), axis=-1)
    major = component(axis)
    face = 2 * axis + (major < 0)
    ma = np.abs(major)
    sc = _SC_SIGN[face] * component(_SC_AXIS[face]) / ma
    tc = _TC_SIGN[face] * component(_TC_AXIS[face]) / ma
    return face, 0.5 * size * (sc + 1.0), 0.5 * size * (tc + 1.0)


def cube_texel_solid_angles(size: int) -> np.ndarray:
    """Exact solid angle (sr) of each texel of an S x S face, ``[S, S]`` float64 (any face).

    The region [0, a] x [0, b] of a face at unit distance subtends atan2(a b, sqrt(a^2 + b^2 + 1));
    a texel is the signed sum over its four corners.  The six faces sum to 4 pi.
    """
    edges = np.linspace(-1.0, 1.0, size + 1)
    a, b = np.meshgrid(edges, edges, indexing="xy")
    corner = np.arctan2(a * b, np.sqrt(a * a + b * b + 1.0))
    return corner[1:, 1:] - corner[:-1, 1:] - corner[1:, :-1] + corner[:-1, :-1]


# --- angular map and mirror ball (disc maps) -----------------------------------------------------


def _disc_uv(x: ArrayLike, y: ArrayLike, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalised disc coordinates: u right, v up, the inscribed disc is the unit disc."""
    u = 2.0 * np.asarray(x, dtype=np.float64) / size - 1.0
    v = 1.0 - 2.0 * np.asarray(y, dtype=np.float64) / size
    return u, v


def _disc_xy(u: np.ndarray, v: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    return 0.5 * size * (u + 1.0), 0.5 * size * (1.0 - v)


def _from_polar(
    u: np.ndarray, v: np.ndarray, sin_theta: np.ndarray, axial: np.ndarray, r: np.ndarray
) -> np.ndarray:
    """Direction with in-plane part sin_theta * (u, v) / r and z component ``axial``."""
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(r > 0.0, sin_theta / r, 0.0)
    return np.stack(np.broadcast_arrays(u * scale, v * scale, axial), axis=-1)


def _to_polar(dx: np.ndarray, dy: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Disc point at radius r along the in-plane direction of (dx, dy); (r, 0) when undefined."""
    rho = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_a = np.where(rho > 0.0, dx / rho, 1.0)
        sin_a = np.where(rho > 0.0, dy / rho, 0.0)
    return r * cos_a, r * sin_a


def angular_to_dir(x: ArrayLike, y: ArrayLike, size: int) -> np.ndarray:
    """Directions of angular-map pixel coordinates: r = theta / pi, theta measured from -Z."""
    u, v = _disc_uv(x, y, size)
    r = np.minimum(np.hypot(u, v), 1.0)
    theta = np.pi * r
    return _from_polar(u, v, np.sin(theta), -np.cos(theta), np.hypot(u, v))


def dir_to_angular(dirs: ArrayLike, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Angular-map pixel coordinates of unit directions (inside the inscribed disc)."""
    dx, dy, dz = _split(dirs)
    r = np.arctan2(np.hypot(dx, dy), -dz) / np.pi
    return _disc_xy(*_to_polar(dx, dy, r), size)


def mirrorball_to_dir(x: ArrayLike, y: ArrayLike, size: int) -> np.ndarray:
    """Directions of mirror-ball pixel coordinates: the reflection of a view ray -Z off the sphere.

    Sphere normal n = (u, v, sqrt(1 - r^2)); reflected direction -Z - 2 (n . -Z) n =
    (2 n_z u, 2 n_z v, 2 n_z^2 - 1), i.e. theta = 2 asin(r) from +Z.
    """
    u, v = _disc_uv(x, y, size)
    r2 = np.minimum(u * u + v * v, 1.0)
    nz = np.sqrt(1.0 - r2)
    return _from_polar(u, v, 2.0 * nz * np.sqrt(r2), 2.0 * nz * nz - 1.0, np.hypot(u, v))


def dir_to_mirrorball(dirs: ArrayLike, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Mirror-ball pixel coordinates of unit directions: r = sin(theta / 2), theta from +Z."""
    dx, dy, dz = _split(dirs)
    r = np.sin(0.5 * np.arctan2(np.hypot(dx, dy), dz))
    return _disc_xy(*_to_polar(dx, dy, r), size)


# --- cube layouts --------------------------------------------------------------------------------


class Layout(NamedTuple):
    """Where the six GL faces sit in one image: a grid of ``columns x rows`` face tiles.

    ``tiles[f] = (column, row, flip_rows, flip_cols)``: face f fills that tile, its rows and/or
    columns reversed (both: turned 180 degrees).
    """

    columns: int
    rows: int
    tiles: tuple[tuple[int, int, bool, bool], ...]


_PLAIN, _TURNED = (False, False), (True, True)
_MIRROR_COLS, _MIRROR_ROWS = (False, True), (True, False)

#: Cube layouts in GL face order +X, -X, +Y, -Y, +Z, -Z.  The crosses are unfoldings of the cube
#: in which every shared face edge is also adjacent in the image::
#:
#:     cross-h (4 x 3)          cross-v (3 x 4)      strip-h (6 x 1): +X -X +Y -Y +Z -Z
#:     .  +Y  .   .             .  +Y  .            strip-v (1 x 6): the same, top to bottom
#:     -X +Z  +X  -Z            -X +Z  +X
#:     .  -Y  .   .             .  -Y  .
#:                              .  -Z* .            (* stored turned 180 degrees)
#:
#: ``exr-cube`` is OpenEXR's ``envmap = cube`` layout (ImfEnvmap.h): a vertical strip whose faces
#: are the GL faces mirrored, left-right for the X and Z faces and top-bottom for the Y faces.
_CROSS = ((2, 1), (0, 1), (1, 0), (1, 2), (1, 1))  # (column, row) of +X -X +Y -Y +Z in a cross
_ROWS = tuple((0, f) for f in range(6))


def _grid(
    columns: int,
    rows: int,
    positions: Sequence[tuple[int, int]],
    flips: Sequence[tuple[bool, bool]] = (_PLAIN,) * 6,
) -> Layout:
    tiles = tuple(
        (c, r, flip_rows, flip_cols)
        for (c, r), (flip_rows, flip_cols) in zip(positions, flips, strict=True)
    )
    return Layout(columns, rows, tiles)


LAYOUTS: dict[str, Layout] = {
    "cross-h": _grid(4, 3, (*_CROSS, (3, 1))),
    "cross-v": _grid(3, 4, (*_CROSS, (1, 3)), (*(_PLAIN,) * 5, _TURNED)),
    "strip-h": _grid(6, 1, tuple((f, 0) for f in range(6))),
    "strip-v": _grid(1, 6, _ROWS),
    "exr-cube": _grid(1, 6, _ROWS, (_MIRROR_COLS,) * 2 + (_MIRROR_ROWS,) * 2 + (_MIRROR_COLS,) * 2),
}


def layout_face_size(layout: str, width: int, height: int) -> int | None:
    """Face size S if a ``width x height`` image fits ``layout`` exactly, else None."""
    grid = LAYOUTS[layout]
    size = width // grid.columns
    if size < 1 or width != grid.columns * size or height != grid.rows * size:
        return None
    return size


def layout_to_faces(image: np.ndarray, layout: str) -> np.ndarray:
    """Cut a layout image ``[H, W, C]`` into GL faces ``[6, S, S, C]`` (C-contiguous copy)."""
    grid = LAYOUTS[layout]
    size = image.shape[1] // grid.columns
    faces = np.empty((6, size, size, *image.shape[2:]), dtype=image.dtype)
    for f, (col, row, flip_rows, flip_cols) in enumerate(grid.tiles):
        tile = image[row * size : (row + 1) * size, col * size : (col + 1) * size]
        faces[f] = tile[:: -1 if flip_rows else 1, :: -1 if flip_cols else 1]
    return faces


def faces_to_layout(faces: np.ndarray, layout: str, fill: float = 0.0) -> np.ndarray:
    """Inverse of :func:`layout_to_faces`: GL faces ``[6, S, S, C]`` -> layout image ``[H, W, C]``.

    Tiles no face uses are set to ``fill``.
    """
    grid = LAYOUTS[layout]
    size = faces.shape[1]
    shape = (grid.rows * size, grid.columns * size, *faces.shape[3:])
    image = np.full(shape, fill, dtype=faces.dtype)
    for f, (col, row, flip_rows, flip_cols) in enumerate(grid.tiles):
        tile = faces[f, :: -1 if flip_rows else 1, :: -1 if flip_cols else 1]
        image[row * size : (row + 1) * size, col * size : (col + 1) * size] = tile
    return image
