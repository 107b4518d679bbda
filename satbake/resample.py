"""Compiled footprint resampling of equirect and cube probes into paraboloid / cube texels.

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

Rows run in parallel; the kernels are compiled ahead of time (``native/resample.cpp``).

**Plans.**  Where a bake reads the source depends only on the geometry (projection, rotation /
mirror, output size, padding, sub-samples), not on the pixels, nor on the source's size: the
reader finds a sub-sample's source face and its position ``(u, v)`` as fractions of that face
first, and only then its pixel coordinates (linear in the source size).  The first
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

import threading
from collections import OrderedDict
from typing import Any, TypeGuard

import numpy as np

from satbake import native
from satbake import projections as proj
from satbake.cube import gl_basis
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


def _dp_kernel(
    kind: int,
    table: np.ndarray,
    axes: np.ndarray,
    rot: np.ndarray,
    coords: np.ndarray,
    texel: float,
    k: int,
    out: np.ndarray,
    plan_f: np.ndarray,
    plan_uv: np.ndarray,
    plan_w: np.ndarray,
) -> None:
    """Fill the dual-paraboloid faces ``out``, recording the plan unless its arrays are empty."""
    native.load("resample").dual_paraboloid(
        kind, table, axes, rot, coords, texel, k, out, plan_f, plan_uv, plan_w
    )


def _cube_kernel(
    kind: int,
    table: np.ndarray,
    axes: np.ndarray,
    rot: np.ndarray,
    basis: np.ndarray,
    size: int,
    k: int,
    out: np.ndarray,
    plan_f: np.ndarray,
    plan_uv: np.ndarray,
    plan_w: np.ndarray,
) -> None:
    """Fill the cube faces ``out``, recording the plan unless its arrays are empty."""
    native.load("resample").cube(
        kind, table, axes, rot, basis, size, k, out, plan_f, plan_uv, plan_w
    )


def _apply_kernel(
    kind: int,
    table: np.ndarray,
    plan_f: np.ndarray,
    plan_uv: np.ndarray,
    plan_w: np.ndarray,
    k2: int,
    out: np.ndarray,
) -> None:
    """``out[texel]`` (``[T, 3]``): the plan's ``k2`` recorded sub-samples per texel, read and
    weighted in the order the kernels above read them (so the result is bit-identical)."""
    native.load("resample").apply_plan(kind, table, plan_f, plan_uv, plan_w, k2, out)
