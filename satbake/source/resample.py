"""Compiled resampling of equirect and cube probes into paraboloid / cube texels.

**Equirect sources: exact footprints** (``native/footprint.hpp``).  Every output texel is the
area-weighted mean of the source's pixels over the part of the sphere the texel covers, the
pixels read as constant over their own rectangle (nothing is interpolated between them), so:

* the energy of any source pixel reaches the texels that cover it, wherever it is: at a pole, in
  a 4096-pixel row narrower than one output texel, on a texel edge (a bright pixel keeps its
  energy to 1e-5 at the poles, where point sampling kept 0-180 %);
* a constant source gives exactly that constant;
* the sum over a face grid of value x solid angle is the source's energy over the grid's
  footprint, to the polygon error below.

How: ``(u, z) = (atan2(x, -z) / 2 pi + 1/2, y)`` in the source frame is an equal-area chart in
which every source pixel is a rectangle.  Each texel's boundary (its four grid edges, split
until straight in the chart to 1e-3 of their length) is a polygon there, and the integral of the
pixels over it is, by Green's theorem, the loop integral of the rows' prefix sums, evaluated
exactly pixel by pixel along each edge; a texel round a pole adds that pole's cap.  Neighbouring
texels share their edges, so area moves between them and is never lost; a texel's value is
energy over the area of the same polygon (so a constant stays exact), and that area is within
1.3e-3 of the texel's true solid angle (2.7e-3 by the flatness bound).  Cost about that of 3 x 3
supersampling: 1024 x 512 to 512-texel faces 0.33 s on 2 threads (0.23 s supersampled), 4096 x
2048 to 2048: 3.1 s (3.3 s).

Texels cut by the horizon r = 1 hold the mean of their whole footprint, both hemispheres, as the
summed-area tables need (a box over the rim integrates both parts).  A lookup restricted to the
disc therefore counts a light within one texel (2 sqrt 2 / N rad) of the horizon on both faces'
rim texels by their disc fractions: that light's energy is off by up to the share of it in that
band (measured: 1 % for a single 1024 x 512 pixel on the horizon at N = 512), everything else is
exact.

**Cube sources** (and ``supersample``, ignored for equirect): each texel is the weighted mean of
``k x k`` stratified sub-samples read bilinearly as :meth:`satbake.source.probe.Probe.lookup` does
(cube sources by the major axis, GL face, on faces padded by one texel from their neighbours):

* dual-paraboloid texel (i, j) of face f: sub-samples at
  ``(s, t) = c_(i,j) + ((a + 1/2) / k - 1/2) 2 / N``, weights ``J = 4 / (1 + s^2 + t^2)^2``,
  direction ``(2 s, +-(1 - r^2), 2 t) / (1 + r^2)``;
* cube texel (i, j) of GL face f: sub-samples at pixel ``(i + (a + 1/2) / k, j + (b + 1/2) / k)``,
  weights ``(1 + u^2 + v^2)^(-3/2)``, direction through the face plane (OpenGL 4.6 table 8.19).

Each direction is taken to the source frame by ``to_source`` (rotation / mirror, row-major 3 x 3).

**Plans.**  Where a bake reads the source depends only on the geometry (projection, rotation /
mirror, output size, padding, sub-samples), not on the pixels, nor on the source's size.  The
first resampling of a geometry can record it: for equirect sources every texel's boundary in the
chart (a :class:`FootprintPlan`), for cube sources each sub-sample's face, ``(u, v)`` and weight
(28 bytes).  A later probe of the same geometry in the same process (batch workers, the watch
daemon), of any size, replays it, bit-identical, skipping the trigonometry.  Plans are kept up to
:data:`PLAN_CACHE_BYTES` in all (``$SATBAKE_PLAN_CACHE_MIB``; 0 by default, so a one-probe
process pays nothing for recording, and equirect geometry is then built and dropped a few rows at
a time; batch workers use 256 MiB), least recently used dropped first; a plan over half of it is
not kept.
"""

from __future__ import annotations

import contextlib
import threading
from collections import OrderedDict
from collections.abc import Iterator
from typing import Any, TypeGuard

import numpy as np

from satbake import native
from satbake.config import plan_cache_bytes
from satbake.geometry import projections as proj
from satbake.source.probe import CUBE_PROJECTIONS, Probe, pad_cube

EQUIRECT, CUBE = 0, 1  # source kinds of the compiled reader


def supports(source: object) -> TypeGuard[Probe]:
    """True when ``source`` is an equirect or cube-layout :class:`~satbake.source.probe.Probe`
    (cross, strip, faces) of RGB pixels: the projections these kernels read."""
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
    (:func:`satbake.source.probe.pad_cube`, as ``Probe.lookup`` reads them), and per face the source
    axis and sign of its s and t coordinates (``satbake.geometry.projections``: sc, tc).
    """
    axes = np.zeros((6, 4))
    if source.projection == "equirect":
        return EQUIRECT, np.ascontiguousarray(source.pixels[None], dtype=np.float32), axes
    axes[:, 0], axes[:, 1] = proj._SC_AXIS, proj._SC_SIGN
    axes[:, 2], axes[:, 3] = proj._TC_AXIS, proj._TC_SIGN
    return CUBE, np.ascontiguousarray(pad_cube(source.pixels), dtype=np.float32), axes


def exact(source: Probe) -> bool:
    """True when ``source`` is resampled by exact footprints (an equirect probe), not by
    sub-samples."""
    return source.projection == "equirect"


def dual_paraboloid(
    source: Probe, size: int, padding: int, supersample: int, coords: np.ndarray
) -> np.ndarray:
    """Faces ``[2, M, M, 3]`` float32 (front, back), ``M = size + 2 padding``: see module doc.
    ``supersample`` and ``coords`` (the texel centres' s or t,
    :func:`satbake.geometry.paraboloid.coordinates`) apply to cube sources only."""
    if exact(source):
        m = size + 2 * padding
        out = np.empty((2, m, m, 3), dtype=np.float32)
        key: tuple[object, ...] = ("dp-footprints", _to_source(source).tobytes(), size, padding)
        with _footprint_plan(key, 2 * (m + 1) ** 2) as (plan, record):
            rot = _to_source(source)
            args = (_pixels(source), rot, size, padding, plan, record, out, _NO_AREA)
            _run("paraboloid_footprints", *args)
        return out
    c = np.ascontiguousarray(coords, dtype=np.float64)
    out = np.empty((2, c.size, c.size, 3), dtype=np.float32)
    _sub_samples(source, "dual_paraboloid", (c, 2.0 / size), (size, padding), supersample, out)
    return out


def cube(source: Probe, size: int, supersample: int, basis: np.ndarray) -> np.ndarray:
    """Cube faces ``[6, S, S, 3]`` float32 in GL cube-map addressing: see module doc.
    ``basis``: :func:`satbake.geometry.cube.gl_basis`; ``supersample`` applies to cube sources
    only."""
    out = np.empty((6, size, size, 3), dtype=np.float32)
    basis = np.ascontiguousarray(basis, dtype=np.float64)
    if exact(source):
        key: tuple[object, ...] = ("cube-footprints", _to_source(source).tobytes(), size)
        with _footprint_plan(key, 6 * (size + 1) ** 2) as (plan, record):
            rot = _to_source(source)
            args = (_pixels(source), rot, basis, size, plan, record, out, _NO_AREA)
            _run("cube_footprints", *args)
        return out
    _sub_samples(source, "cube", (basis, int(size)), (size,), supersample, out)
    return out


def _sub_samples(
    source: Probe,
    kernel: str,
    output_args: tuple[object, ...],
    output_key: tuple[object, ...],
    supersample: int,
    out: np.ndarray,
) -> None:
    """Fill ``out`` by ``k x k`` sub-samples per texel (cube sources): replay the plan stored
    for this geometry, else run ``kernel`` (``dual_paraboloid`` or ``cube``, with the output's
    own arguments ``output_args``) and keep the plan it records.  ``output_key``: what, besides
    the source's geometry, the plan depends on (the output's size and padding)."""
    kind, table, axes = _source_table(source)
    rot = _to_source(source)
    k = int(supersample)
    key = (kernel, kind, table.shape[0], axes.tobytes(), rot.tobytes(), *output_key, k)
    stored = _stored(key)
    if stored is not None:
        _run("apply_plan", kind, table, *stored, k * k, out.reshape(-1, 3))
        return
    plan = _new_plan(out.size // 3 * k * k)
    _run(kernel, kind, table, axes, rot, *output_args, k, out, *plan)
    _store_plan(key, plan)


def _run(kernel: str, *args: object) -> None:
    """Run the compiled resampling kernel ``kernel`` (the one place the tests interrupt them).

    ``paraboloid_footprints`` / ``cube_footprints``: exact footprints; ``dual_paraboloid`` /
    ``cube``: sub-samples, recording the plan unless its arrays are empty; ``apply_plan``: a
    recorded plan's sub-samples, read and weighted in the order those kernels read them (so the
    result is bit-identical).
    """
    getattr(native.load("resample"), kernel)(*args)


_NO_AREA = np.zeros(0)  # (the footprint kernels' optional per-texel polygon areas: not wanted)


def _pixels(source: Probe) -> np.ndarray:
    return np.ascontiguousarray(source.pixels, dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Resampling plans: what a bake of another probe of the same geometry reuses.


PLAN_CACHE_BYTES = plan_cache_bytes()  # all plans kept, least recently used dropped first
PLAN_BYTES_PER_SAMPLE = 4 + 16 + 8  # face index, (u, v), weight
FOOTPRINT_BYTES_PER_POINT = 40  # a grid point's chart position and its share of edge points

Plan = Any  # a native FootprintPlan (no type stubs), or (face, uv, weight) sub-sample arrays
_plans: OrderedDict[tuple[object, ...], Plan] = OrderedDict()
_plans_lock = threading.Lock()


def _plan_bytes(plan: Plan) -> int:
    if isinstance(plan, tuple):
        return sum(a.nbytes for a in plan)
    return int(plan.nbytes)


def _stored(key: tuple[object, ...]) -> Plan | None:
    """The plan stored under ``key`` (now the most recently used), or None."""
    with _plans_lock:
        plan = _plans.get(key)
        if plan is not None:
            _plans.move_to_end(key)
        return plan


def _keep(key: tuple[object, ...], plan: Plan) -> None:
    """Store a completely recorded plan, dropping the least recently used past the budget."""
    with _plans_lock:
        _plans[key] = plan
        while sum(_plan_bytes(p) for p in _plans.values()) > PLAN_CACHE_BYTES:
            _plans.popitem(last=False)


@contextlib.contextmanager
def _footprint_plan(key: tuple[object, ...], grid_points: int) -> Iterator[tuple[Plan, bool]]:
    """(plan, record) for an exact-footprint kernel: the stored plan (record False), a new one
    to record and keep (when it would fit in half of :data:`PLAN_CACHE_BYTES`), or an empty one
    not to record (the kernel then builds geometry a few rows at a time and drops it)."""
    plan = _stored(key)
    if plan is not None:
        yield plan, False
        return
    plan = native.load("resample").FootprintPlan()
    record = grid_points * FOOTPRINT_BYTES_PER_POINT <= PLAN_CACHE_BYTES // 2
    yield plan, record
    if record and not plan.empty and plan.nbytes <= PLAN_CACHE_BYTES // 2:
        _keep(key, plan)


def _new_plan(samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arrays for a kernel to record a plan into, or empty ones (record nothing) when the plan
    would take more than half of :data:`PLAN_CACHE_BYTES`."""
    if samples * PLAN_BYTES_PER_SAMPLE > PLAN_CACHE_BYTES // 2:
        return np.zeros(0, np.int32), np.zeros((0, 2)), np.zeros(0)
    return np.empty(samples, np.int32), np.empty((samples, 2)), np.empty(samples)


def _store_plan(key: tuple[object, ...], plan: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Keep a plan the kernel has completely recorded (never a partial one)."""
    if plan[2].size:
        _keep(key, plan)


def clear_plans() -> None:
    """Forget every stored resampling plan (frees their memory)."""
    with _plans_lock:
        _plans.clear()
