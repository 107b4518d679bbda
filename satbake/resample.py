"""Compiled (numba) footprint resampling of equirect and cube probes into paraboloid / cube texels.

The numpy path (:func:`satbake.paraboloid.to_dual_paraboloid`, :func:`satbake.cube.from_source`
over :meth:`satbake.probe.Probe.lookup`) builds direction arrays for every sub-sample and reads
them back; for an equirect or cube-layout source these kernels do the same arithmetic per
sub-sample in one fused loop (float64 throughout, the same formulas, so results agree to rounding;
tests compare the two paths):

* dual-paraboloid texel (i, j) of face f: ``k x k`` stratified sub-samples at
  ``(s, t) = c_(i,j) + ((a + 1/2) / k - 1/2) 2 / N``, weights ``J = 4 / (1 + s^2 + t^2)^2``
  (steradians per unit area), direction ``(2 s, +-(1 - r^2), 2 t) / (1 + r^2)``;
* cube texel (i, j) of GL face f: sub-samples at pixel ``(i + (a + 1/2) / k, j + (b + 1/2) / k)``,
  weights ``(1 + u^2 + v^2)^(-3/2)``, direction through the face plane (OpenGL 4.6 table 8.19);
* each direction is taken to the source frame by ``to_source`` (rotation / mirror, row-major
  3 x 3), then read bilinearly as :meth:`satbake.probe.Probe.lookup` does: equirect pixel
  coordinates ``x = W (atan2(x, -z) / 2 pi + 1/2)``, ``y = H acos(y) / pi`` (x wraps,
  y clamps); cube sources by the major axis (GL face, ``satbake.projections.dir_to_cube``) on
  faces padded by one texel from their neighbours (clamped at the padded edge).

Rows run in parallel (``prange``); compiled once, cached on disk beside this module.

**Plans.**  Where a bake reads the source depends only on the geometry (projection, rotation /
mirror, output size, padding, sub-samples), not on the pixels, nor on the source's size: the
reader finds a sub-sample's source face and its position ``(u, v)`` as fractions of that face
first, and only then its pixel coordinates (``_pixel_xy``, linear in the source size).  The first
resampling of a geometry records, per sub-sample, the face, ``(u, v)`` and weight (28 bytes); a
later probe of the same geometry in the same process (batch workers, the watch daemon), of any
size, replays them with only the bilinear reads, in the same order and the same arithmetic, so the
result is bit-identical and the trigonometry (most of the cost) is skipped.  Plans are kept up
to :data:`PLAN_CACHE_BYTES` in all (``$SATBAKE_PLAN_CACHE_MIB``; 0 by default, so a one-probe
process pays nothing for recording; batch workers use 256 MiB), least recently used dropped
first; a plan over half of it is not kept.  Measured here (one thread): an equirect 1024 x 512
to cube 512 takes 0.16 s, replayed 0.04 s; to 256-texel faces with 3 x 3 sub-samples 0.10 s,
replayed 0.025 s.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import Any, TypeGuard

import numba
import numpy as np

from satbake import projections as proj
from satbake.cube import gl_basis, texel_sample
from satbake.paraboloid import coordinates
from satbake.plans import plan_cache_bytes
from satbake.probe import CUBE_PROJECTIONS, Probe, _pad_cube

EQUIRECT, CUBE = 0, 1  # source kinds of the compiled reader


def supports(source: Any) -> TypeGuard[Probe]:
    """True when ``source`` is an equirect or cube-layout :class:`~satbake.probe.Probe` (cross,
    strip, faces) of RGB pixels: the projections these kernels read."""
    if not isinstance(source, Probe) or source.pixels.shape[-1] != 3:
        return False
    if source.projection == "equirect":
        return source.pixels.ndim == 3
    return source.projection in CUBE_PROJECTIONS and source.pixels.ndim == 4


def _to_source(source: Probe) -> np.ndarray:
    matrix = source.world_to_source
    return np.eye(3) if matrix is None else np.ascontiguousarray(matrix, dtype=np.float64)


def _source_table(source: Probe) -> tuple[int, np.ndarray, np.ndarray]:
    """(kind, images ``[F, H, W, 3]`` float32, per-face axes ``[6, 4]``) for the reader.

    Equirect: one image.  Cube: the six GL faces padded by one texel from their neighbours
    (:func:`satbake.probe._pad_cube`, as ``Probe.lookup`` reads them), and per face the source
    axis and sign of its s and t coordinates (``satbake.projections``: sc, tc).
    """
    axes = np.zeros((6, 4))
    if source.projection == "equirect":
        return EQUIRECT, np.ascontiguousarray(source.pixels[None], dtype=np.float32), axes
    axes[:, 0], axes[:, 1] = proj._SC_AXIS, proj._SC_SIGN
    axes[:, 2], axes[:, 3] = proj._TC_AXIS, proj._TC_SIGN
    return CUBE, np.ascontiguousarray(_pad_cube(source.pixels), dtype=np.float32), axes


def dual_paraboloid(source: Probe, size: int, padding: int, supersample: int) -> np.ndarray:
    """Faces ``[2, M, M, 3]`` float32 (front, back), ``M = size + 2 padding``: see module doc."""
    kind, table, axes = _source_table(source)
    c = coordinates(size, padding)
    out = np.empty((2, c.size, c.size, 3), dtype=np.float32)
    k = int(supersample)
    rot = _to_source(source)
    key = ("dp", kind, table.shape[0], axes.tobytes(), rot.tobytes(), size, padding, k)
    if not _apply_cached(key, kind, table, k, out):
        plan = _new_plan(out.size // 3 * k * k)
        _dp_kernel(kind, table, axes, rot, c, 2.0 / size, k, out, *plan)
        _store_plan(key, plan)
    return out


def cube(source: Probe, size: int, supersample: int) -> np.ndarray:
    """Cube faces ``[6, S, S, 3]`` float32 in GL cube-map addressing: see module doc."""
    kind, table, axes = _source_table(source)
    out = np.empty((6, size, size, 3), dtype=np.float32)
    basis = np.ascontiguousarray(gl_basis(), dtype=np.float64)
    rot = _to_source(source)
    k = int(supersample)
    key = ("cube", kind, table.shape[0], axes.tobytes(), rot.tobytes(), size, k)
    if not _apply_cached(key, kind, table, k, out):
        plan = _new_plan(out.size // 3 * k * k)
        _cube_kernel(kind, table, axes, rot, basis, int(size), k, out, *plan)
        _store_plan(key, plan)
    return out


# --------------------------------------------------------------------------------------------
# Resampling plans: what a bake of another probe of the same geometry reuses.


PLAN_CACHE_BYTES = plan_cache_bytes()  # all plans kept, least recently used dropped first
PLAN_BYTES_PER_SAMPLE = 4 + 16 + 8  # face index, (u, v), weight

_plans: OrderedDict[tuple[Any, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = OrderedDict()
_plans_lock = threading.Lock()


def _plan_bytes(plan: tuple[np.ndarray, np.ndarray, np.ndarray]) -> int:
    return sum(a.nbytes for a in plan)


def _apply_cached(
    key: tuple[Any, ...], kind: int, table: np.ndarray, k: int, out: np.ndarray
) -> bool:
    """Fill ``out`` from the plan stored under ``key``, if there is one."""
    with _plans_lock:
        plan = _plans.get(key)
        if plan is None:
            return False
        _plans.move_to_end(key)
    _apply_kernel(kind, table, *plan, k * k, out.reshape(-1, 3))
    return True


def _new_plan(samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arrays for a kernel to record a plan into, or empty ones (record nothing) when the plan
    would take more than half of :data:`PLAN_CACHE_BYTES`."""
    if samples * PLAN_BYTES_PER_SAMPLE > PLAN_CACHE_BYTES // 2:
        return np.zeros(0, np.int32), np.zeros((0, 2)), np.zeros(0)
    return np.empty(samples, np.int32), np.empty((samples, 2)), np.empty(samples)


def _store_plan(key: tuple[Any, ...], plan: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Keep a plan the kernel has completely recorded (never a partial one)."""
    if not plan[2].size:
        return
    with _plans_lock:
        _plans[key] = plan
        while sum(_plan_bytes(p) for p in _plans.values()) > PLAN_CACHE_BYTES:
            _plans.popitem(last=False)


def clear_plans() -> None:
    """Forget every stored resampling plan (frees their memory)."""
    with _plans_lock:
        _plans.clear()


@numba.njit(cache=True, inline="always")
def _source_uv(kind, axes, rot, dx, dy, dz):
    """(face, u, v): where a world direction (unit length) reads the source, as fractions of the
    source face (independent of its size, so a plan serves every size; see module doc)."""
    sx = rot[0, 0] * dx + rot[0, 1] * dy + rot[0, 2] * dz
    sy = rot[1, 0] * dx + rot[1, 1] * dy + rot[1, 2] * dz
    sz = rot[2, 0] * dx + rot[2, 1] * dy + rot[2, 2] * dz
    if kind == EQUIRECT:
        f = 0
        # Unit length, so this is Probe.lookup's atan2(|(x, z)|, y) at 2/3 of the cost; acos's
        # error, 1e-16 / sin(theta) rad, stays below 1e-13 rad outside the clamped polar half rows.
        u = math.atan2(sx, -sz) / (2.0 * math.pi) + 0.5
        v = math.acos(min(1.0, max(-1.0, sy))) / math.pi
    else:  # the first major axis, as numpy's argmax
        ax, ay, az = abs(sx), abs(sy), abs(sz)
        axis = 0 if (ax >= ay and ax >= az) else (1 if ay >= az else 2)
        d = (sx, sy, sz)
        major = d[axis]
        f = 2 * axis + (1 if major < 0.0 else 0)
        u = 0.5 * (axes[f, 1] * d[int(axes[f, 0])] / abs(major) + 1.0)
        v = 0.5 * (axes[f, 3] * d[int(axes[f, 2])] / abs(major) + 1.0)
    return f, u, v


@numba.njit(cache=True, inline="always")
def _pixel_xy(kind, table, u, v):
    """Pixel coordinates (texel centres at integers) of face fractions (u, v) in ``table``:
    equirect ``(W u - 1/2, H v - 1/2)``; padded cube faces ``(S u + 1/2, S v + 1/2)``, S = W - 2."""
    height, width = table.shape[1], table.shape[2]
    if kind == EQUIRECT:
        return width * u - 0.5, height * v - 0.5
    size = width - 2
    return size * u + 0.5, size * v + 0.5


@numba.njit(cache=True, inline="always")
def _bilinear_add(kind, table, f, x, y, acc, weight):
    """acc += weight * the bilinear read of source face f at (x, y) (see module doc)."""
    height, width = table.shape[1], table.shape[2]
    x0f = math.floor(x)
    y0f = math.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = int(x0f)
    if kind == EQUIRECT:  # azimuth wraps; u in [0, 1] puts x0 in [-1, W - 1]: no division
        if x0 < 0:
            x0 += width
        if x0 < 0 or x0 >= width:  # (not reached from _source_uv's u; kept for any input)
            x0 = x0 % width
        x1 = x0 + 1
        if x1 == width:
            x1 = 0
    else:
        x1 = min(max(x0 + 1, 0), width - 1)
        x0 = min(max(x0, 0), width - 1)
    y0 = int(y0f)
    y1 = min(max(y0 + 1, 0), height - 1)
    y0 = min(max(y0, 0), height - 1)
    w00 = (1.0 - fx) * (1.0 - fy) * weight
    w01 = fx * (1.0 - fy) * weight
    w10 = (1.0 - fx) * fy * weight
    w11 = fx * fy * weight
    for ch in range(3):
        acc[ch] += (
            table[f, y0, x0, ch] * w00
            + table[f, y0, x1, ch] * w01
            + table[f, y1, x0, ch] * w10
            + table[f, y1, x1, ch] * w11
        )


@numba.njit(cache=True, inline="always")
def _sample(kind, table, axes, rot, dx, dy, dz, acc, weight, n, plan_f, plan_uv, plan_w):
    """Read one sub-sample into ``acc``; record it as sample n when the plan arrays are given."""
    f, u, v = _source_uv(kind, axes, rot, dx, dy, dz)
    x, y = _pixel_xy(kind, table, u, v)
    _bilinear_add(kind, table, f, x, y, acc, weight)
    if plan_w.size:
        plan_f[n] = f
        plan_uv[n, 0] = u
        plan_uv[n, 1] = v
        plan_w[n] = weight


@numba.njit(parallel=True, cache=True)
def _dp_kernel(kind, table, axes, rot, coords, texel, k, out, plan_f, plan_uv, plan_w):
    m = coords.size
    for row in numba.prange(2 * m):
        face = row // m
        j = row - face * m
        sign = 1.0 if face == 0 else -1.0
        acc = np.zeros(3)
        for i in range(m):
            acc[:] = 0.0
            total = 0.0
            n = (row * m + i) * k * k
            for b in range(k):
                t = coords[j] + ((b + 0.5) / k - 0.5) * texel
                for a in range(k):
                    s = coords[i] + ((a + 0.5) / k - 0.5) * texel
                    r2 = s * s + t * t
                    inv = 1.0 / (1.0 + r2)
                    weight = 4.0 * inv * inv
                    dx, dy, dz = 2.0 * s * inv, sign * (1.0 - r2) * inv, 2.0 * t * inv
                    _sample(
                        kind, table, axes, rot, dx, dy, dz, acc, weight, n, plan_f, plan_uv, plan_w
                    )
                    total += weight
                    n += 1
            for ch in range(3):
                out[face, j, i, ch] = acc[ch] / total


@numba.njit(parallel=True, cache=True)
def _cube_kernel(kind, table, axes, rot, basis, size, k, out, plan_f, plan_uv, plan_w):
    for row in numba.prange(6 * size):
        face = row // size
        j = row - face * size
        acc = np.zeros(3)
        for i in range(size):
            acc[:] = 0.0
            total = 0.0
            n = (row * size + i) * k * k
            for b in range(k):
                for a in range(k):
                    dx, dy, dz, weight = texel_sample(basis, face, i, j, a, b, k, size)
                    _sample(
                        kind, table, axes, rot, dx, dy, dz, acc, weight, n, plan_f, plan_uv, plan_w
                    )
                    total += weight
                    n += 1
            for ch in range(3):
                out[face, j, i, ch] = acc[ch] / total


@numba.njit(parallel=True, cache=True)
def _apply_kernel(kind, table, plan_f, plan_uv, plan_w, k2, out):
    """``out[texel]``: the plan's ``k2`` recorded sub-samples per texel, read and weighted in
    the order the kernels above read them (so the result is bit-identical)."""
    for texel in numba.prange(out.shape[0]):
        acc = np.zeros(3)
        total = 0.0
        for n in range(texel * k2, (texel + 1) * k2):
            x, y = _pixel_xy(kind, table, plan_uv[n, 0], plan_uv[n, 1])
            _bilinear_add(kind, table, plan_f[n], x, y, acc, plan_w[n])
            total += plan_w[n]
        for ch in range(3):
            out[texel, ch] = acc[ch] / total
