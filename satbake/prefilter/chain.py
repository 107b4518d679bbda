"""Roughness chains: prefiltered radiance per roughness level, from SATs (``docs/chains.md``).

Levels: ``r_k = k / (K - 1)`` (glTF style, K = ``levels``) or an explicit list; level 0 (r = 0) is
the unfiltered face.  Each level is a pair of dual-paraboloid faces of ``N_k`` texels plus a 1-texel
pad (so an engine's bilinear lookups at the rim read real data), ``conventions.md`` section 3.

A level's value at the output texel with axis R is (:mod:`satbake.prefilter.diffuse`
decomposition)::

    L_pre(R) = lights_term(R) + sum_lm Lambda_l c_lm Y_lm(R) + detail(R)

``detail`` is the part the SATs filter, by one of:

``sat``    the lobe's fitted kernel mixture (:mod:`satbake.prefilter.lobes`), component i read
           from an order-``n_i`` table of the 4-channel image ``[D Omega, Omega]`` (detail times
           the texel's exact solid angle, and the solid angle): per component the ratio estimator
           ``Filt(D Omega) / Filt(Omega)`` (sat-math.md 7.3), weighted by the component's share of
           the lobe's energy.  Per texel, the component's pole width ``w_i`` is mapped through the
           paraboloid: the circle of angular radius ``theta_i = 2 atan(sigma_i)`` about R is the
           plane circle with centre ``(r+ + r-) / 2`` and radius ``rho = (r+ - r-) / 2``,
           ``r+- = tan((beta +- theta_i) / 2)``, beta = R's polar angle on the face; so the kernel
           width is ``w_i rho / sigma_i`` (``-> w_i (1 + r^2)`` for small lobes) and its centre
           moves outwards by ``(r+ + r-) / 2 - r`` (rounded to whole texels).  Widths in texels
           ``w N_k / 2`` get the discrete-box correction ``sqrt(w^2 + (n - 1) / n)`` (the source
           texel's own box adds variance 1/12 per axis) and are blended between ``floor`` and
           ``ceil`` (sat-math.md 5.3; never lerped reads).
``sh``     wide lobes, whose bands above ``lmax`` (32) hold at most ``SH_TAIL`` of their L1 mass
           (:meth:`Lobe.sh_tail`; GGX r >= 0.4): no detail term at all.  Filtering the detail by
           those bands moves the result by at most ``sh_tail x max |detail|`` (<= 0.3 % of the
           light cap), far below a SAT mixture's fit error (1.5-7 % L1); the smooth part is
           evaluated exactly at the output texels, cube texels included (no resampling).
``brute``  rough lobes with a larger tail (Phong r >= 0.7): the residual by brute force over
           64-texel faces (no SAT).

Resolution of level k: ``N_k = N / 2^m``, the smallest with texel angle at the face centre
``4 / N_k <= theta_50 / 4`` (four texels across the lobe's median radius), at least 16.
Tables are padded by inversion (never clamped) with ``P_k`` from the widest kernel at the rim.
Output texels beyond ``r = 1 + 1.5 (2 / N_k)`` (corners, never read by a lookup) are filled from
the other face by inversion.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from satbake import native
from satbake.geometry import cube
from satbake.geometry import paraboloid as pb
from satbake.geometry.cube import cube_size
from satbake.prefilter.diffuse import (
    DETAIL_SH_ORDER,
    Environment,
    band_index,
    brute_residual,
    downsample,
    extend,
    face_grid,
    lights_term,
    sh_evaluate_faces,
)
from satbake.prefilter.lobes import Lobe, Mixture, _quadrature, ignore_underflow, mixture
from satbake.prefilter.sh import sh_evaluate_cube
from satbake.sat.tables import EncodingPlan, SatTable, lattice_weights, plan_encoding
from satbake.settings import padding_for
from satbake.source.faces import to_cube

__all__ = [
    "LEVEL_METHODS",
    "Level",
    "LevelSpec",
    "build_chain",
    "level_size",
    "plan_levels",
    "roughness_levels",
    "sat_filter",
]

LEVEL_METHODS = ("face", "sat", "sh", "brute", "paper")  # how one level is computed
OUTPUT_PADDING = 1
MIN_LEVEL_SIZE = 16
LIGHT_BIN_MIN = 128  # lights are merged per texel of a max(N_k, 128) face (centroid kept)
# wrap words: 64 bits unless a step loses 1e-4 of a channel (sat.plan_encoding); an error
# <= 1e-4 of the detail term is < 3 % of the chain's 0.3 % error budget (docs/chains.md).
TABLE_PRECISION = 1e-4
MIN_SAT_LEVEL_SIZE = 64  # plan_levels: the floor of a sat level's face size
BRUTE_ROUGHNESS = 0.7  # levels at or above this roughness are brute-forced (a 64^2 residual)
SH_TAIL = 3e-3  # plan_levels: a level is "sh" when its lobe's L1 mass above band 32 is below this
_MAX_CONE = 0.95 * math.pi  # beta + theta cap of the width mapping


def roughness_levels(
    levels: int = 6, roughness: tuple[float, ...] | None = None
) -> tuple[float, ...]:
    """Roughness of each level: explicit ``roughness``, else ``k / (levels - 1)``."""
    if roughness is not None:
        values = tuple(float(r) for r in roughness)
    else:
        if levels < 1:
            raise ValueError(f"levels must be >= 1, not {levels}")
        values = tuple(k / (levels - 1) for k in range(levels)) if levels > 1 else (0.0,)
    if any(not 0.0 <= r <= 1.0 for r in values):
        raise ValueError(f"roughness values must lie in [0, 1], got {values}")
    return values


QUALITY_TEXELS = {"default": 4, "draft": 2}  # face-centre texels across a lobe's median radius


def _auto_method(lobe: Lobe, brute_roughness: float) -> str:
    if lobe.is_delta:
        return "face"
    if lobe.sh_tail(DETAIL_SH_ORDER) <= SH_TAIL:
        return "sh"
    return "brute" if lobe.roughness >= brute_roughness else "sat"


def _prefiltered_sh(env: Environment, lobe: Lobe) -> np.ndarray:
    """The residual's SH prefiltered by the lobe: ``Lambda_l c_lm``."""
    return np.asarray(env.sh * lobe.funk_hecke(env.lmax)[band_index(env.lmax)][:, None])


def level_size(lobe: Lobe, base_size: int, texels: int = 4) -> int:
    """``N_k``: ``base_size / 2^m``, the smallest with ``4 / N_k <= theta_50 / texels``, >= 16
    (``4 / N`` radians: a face-centre texel)."""
    if lobe.is_delta:
        return base_size
    target = 4.0 * texels / max(lobe.cone(0.5), 1e-9)
    size = base_size
    while size % 2 == 0 and size // 2 >= max(target, MIN_LEVEL_SIZE):
        size //= 2
    return size


@dataclass(frozen=True)
class LevelSpec:
    """One chain level: index, lobe, output size N_k, method (face / sat / sh / brute / paper)."""

    index: int
    lobe: Lobe
    size: int
    method: str

    @property
    def roughness(self) -> float:
        return self.lobe.roughness


def plan_levels(
    lobe_kind: str,
    roughness: tuple[float, ...],
    base_size: int,
    brute_roughness: float = BRUTE_ROUGHNESS,
    chain_method: str = "auto",
    quality: str = "default",
) -> list[LevelSpec]:
    """One :class:`LevelSpec` per roughness (sizes non-increasing along the chain).

    ``chain_method`` ``auto``: ``face`` for r = 0; ``sh`` when the lobe's tail above the SH
    bands is below :data:`SH_TAIL`; else ``brute`` from ``brute_roughness`` on, ``sat`` below
    it.  ``paper``: every
    filtered level by the paper's single variance-matched tent (kept as the baseline).
    ``quality``: :data:`QUALITY_TEXELS`.  ``sat`` levels are at least
    :data:`MIN_SAT_LEVEL_SIZE` texels (or the base size): their smooth + detail part is
    interpolated to the cube texels, and at 32 texels (7 degrees) that interpolation dominated
    the r = 0.6 error (0.3-0.6 % against 0.1-0.2 % at 64, bench/time_vs_error.py probes).
    """
    texels = QUALITY_TEXELS[quality]
    specs = []
    previous = base_size
    for k, r in enumerate(roughness):
        lobe = Lobe(lobe_kind, r)
        size = min(previous, level_size(lobe, base_size, texels))
        method = _auto_method(lobe, brute_roughness)
        if method == "sat":
            while size < MIN_SAT_LEVEL_SIZE and 2 * size <= min(previous, base_size):
                size *= 2
        if chain_method == "paper" and not lobe.is_delta:
            method = "paper"
        specs.append(LevelSpec(k, lobe, size, method))
        previous = size if k else previous
    return specs


WORKING_OVERSAMPLE = 2  # satbake.pipeline.plan: working faces this many times the finest level


@dataclass
class Level:
    """One computed level: ``faces`` float32 ``[2, N_k + 2, N_k + 2, 3]`` (padding 1)."""

    spec: LevelSpec
    faces: np.ndarray
    padding: int = OUTPUT_PADDING
    info: dict[str, Any] = field(default_factory=dict)
    rest: np.ndarray | None = None  # faces minus the lights' exact term (float64), sat / brute
    lights: Any = None  # the (binned) lights of this level

    @property
    def size(self) -> int:
        return self.spec.size


# --------------------------------------------------------------------------------------------
# Fast SAT evaluation (compiled).  Reference: SatTable.sample; tests compare the two.


def sat_filter(
    table: SatTable, rows: np.ndarray, cols: np.ndarray, widths: np.ndarray
) -> np.ndarray:
    """Centred filters at integer texels with per-texel integer widths, float64 ``[K, C]``.

    The same values as :meth:`SatTable.sample` (the reference gather), evaluated compiled
    (texels in parallel, every anchor's corners read once for all channels, each channel's sums
    in the reference's corner order).  Every read must lie inside the table (the caller pads;
    checked here).
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64).ravel()
    cols = np.ascontiguousarray(cols, dtype=np.int64).ravel()
    widths = np.ascontiguousarray(widths, dtype=np.int64).ravel()
    if rows.size == 0:
        return np.zeros((0, table.channels))
    if np.any(widths < 1) or (table.encoding == "wrap" and widths.max() > table.plan.max_width):
        raise ValueError(f"widths must lie in [1, {table.plan.max_width}]")
    if not np.all(table.fits(rows, cols, widths)):
        raise ValueError("a kernel leaves the table: the faces need more padding")
    plan = table.plan
    coef = lattice_weights(table.order).astype(np.int64)
    offset = np.asarray(plan.offset, dtype=np.float64)
    data = np.ascontiguousarray(table.data)
    args = (rows, cols, widths, coef)
    out = np.empty((rows.size, table.channels))
    kernels = native.load("chain")
    if table.encoding != "wrap":  # float32 or float64 tables, read as float64
        kernels.filter_float(data, *args, np.ones(table.channels), offset, out)
        return out
    assert plan.step is not None
    step = np.asarray(plan.step, dtype=np.float64)
    if plan.bits == 64:
        kernels.filter_u64(data.view(np.uint64)[..., 0], *args, step, offset, out)
    else:
        kernels.filter_u128(data, *args, step, offset, out)
    return out


# --------------------------------------------------------------------------------------------
# Per-texel kernel geometry.


def component_geometry(
    comp_sigma: float, comp_width: float, r0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(width, radial shift) in s-units of a pole component moved to face radius ``r0``."""
    beta = 2.0 * np.arctan(r0)
    theta = 2.0 * math.atan(comp_sigma)
    r_plus = np.tan(np.minimum(beta + theta, _MAX_CONE) / 2.0)
    r_minus = np.tan((beta - theta) / 2.0)
    centre = 0.5 * (r_plus + r_minus)
    rho = 0.5 * (r_plus - r_minus)
    return comp_width * rho / comp_sigma, centre - r0


def discrete_variance(order: int, width: np.ndarray, parity: bool = False) -> np.ndarray:
    """Per-axis variance (texels^2) of the centred order-n SAT kernel of integer ``width`` applied
    to a texel image: ``n (w^2 - 1) / 12`` (sat-math.md 1.3), ``+ 1/4`` when ``n (w - 1)`` is odd
    (the two averaged anchors), ``+ 1/12`` (each texel is a box average of the continuous image).
    The 1/4 is left out of the matching (``parity=False``, the default): measured on the shared
    probes, matching it raised the r = 0.4 GGX error from 0.5 % to 0.7 %.
    """
    w = np.asarray(width, dtype=np.float64)
    odd = (order * (np.asarray(width) - 1)) % 2 if parity else 0
    return np.asarray(order * (w * w - 1.0) / 12.0 + 0.25 * odd + 1.0 / 12.0)


def blend_widths(order: int, texels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer width ``w0`` and blend ``t`` (result ``(1 - t) F(w0) + t F(w0 + 1)``) whose variance
    equals the continuous kernel's, ``n texels^2 / 12`` (sat-math.md 5.3: blend floor and ceil)."""
    target = order * np.asarray(texels, dtype=np.float64) ** 2 / 12.0
    w0 = np.maximum(np.floor(np.sqrt(np.maximum(12.0 * target / order + 1.0, 1.0))), 1.0)
    w0 = w0.astype(np.int64) + 1
    for _ in range(3):  # step down until v(w0) <= target (v is increasing for w >= 1)
        too_big = (discrete_variance(order, w0) > target) & (w0 > 1)
        w0 = np.where(too_big, w0 - 1, w0)
    lo = discrete_variance(order, w0)
    hi = discrete_variance(order, w0 + 1)
    frac = np.clip((target - lo) / (hi - lo), 0.0, 1.0)
    return w0, frac


@dataclass(frozen=True)
class _TexelKernel:
    """Integer centre, floor width and blend fraction of one component at every output texel."""

    order: int
    rows: np.ndarray
    cols: np.ndarray
    floor_width: np.ndarray
    fraction: np.ndarray


def _kernels(
    mix: Mixture,
    size: int,
    padding: int,
    s: np.ndarray,
    t: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
) -> list[_TexelKernel]:
    r0 = np.hypot(s, t)
    ux = np.where(r0 > 0.0, s / np.maximum(r0, 1e-300), 0.0)
    uy = np.where(r0 > 0.0, t / np.maximum(r0, 1e-300), 0.0)
    half = size / 2.0
    out = []
    for comp in mix.components:
        width, shift = component_geometry(comp.sigma(), comp.width, r0)
        w0, frac = blend_widths(comp.order, width * half)
        drow = np.rint(shift * uy * half).astype(np.int64)
        dcol = np.rint(shift * ux * half).astype(np.int64)
        out.append(_TexelKernel(comp.order, rows + drow, cols + dcol, w0, frac))
    return out


def _needed_padding(kernels: list[_TexelKernel], size: int, padding_guess: int) -> int:
    """Smallest padding (texels) so every read of every kernel stays at index >= 1."""
    need = 0
    for k in kernels:
        half = -(-(k.order * k.floor_width) // 2) + 1  # ceil(n (w + 1 - 1) / 2) + 1, ceil width
        lo = np.minimum(k.rows, k.cols) - half - padding_guess
        hi = np.maximum(k.rows, k.cols) + half - padding_guess - (size - 1)
        need = max(need, int(max(-lo.min(), hi.max(), 0)) + 1)
    return need


# --------------------------------------------------------------------------------------------
# Levels.


def _output_grid(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    s, t, dirs = face_grid(size, OUTPUT_PADDING)
    limit = 1.0 + 1.5 * 2.0 / size
    computed = np.hypot(s, t) <= limit
    return s, t, dirs, computed


def _fill_outside(faces: np.ndarray, computed: np.ndarray, size: int) -> None:
    """Fill texels that were not computed from the other face by inversion (bilinear)."""
    c = pb.coordinates(size, OUTPUT_PADDING)
    t, s = np.meshgrid(c, c, indexing="ij")
    todo = ~computed
    r2 = s[todo] ** 2 + t[todo] ** 2
    for face in (pb.FRONT, pb.BACK):
        faces[face][todo] = pb.bilinear(faces[1 - face], s[todo] / r2, t[todo] / r2, OUTPUT_PADDING)


def _detail_sat(
    env: Environment,
    spec: LevelSpec,
    backend: Any,
    encoding: str,
    plain_sh: np.ndarray,
    s: np.ndarray,
    t: np.ndarray,
    computed: np.ndarray,
    info: dict[str, Any],
) -> np.ndarray:
    """The detail term of a ``sat`` level at the computed output texels ``[2, K, 3]``.

    ``plain_sh`` is the smooth part (SH, unfiltered) on the output grid ``[2, N + 2, N + 2, 3]``.
    """
    size = spec.size
    mix = mixture(spec.lobe)
    shares = mix.energy_shares()
    ss, tt = s[computed], t[computed]
    rows0, cols0 = np.nonzero(computed)
    probe = _kernels(mix, size, 0, ss, tt, rows0 - OUTPUT_PADDING, cols0 - OUTPUT_PADDING)
    padding = _needed_padding(probe, size, 0) + 1
    kernels = [
        _TexelKernel(k.order, k.rows + padding, k.cols + padding, k.floor_width, k.fraction)
        for k in probe
    ]
    t0 = time.perf_counter()
    inner = slice(OUTPUT_PADDING, OUTPUT_PADDING + size)
    detail = env.residual_interior(size) - plain_sh[:, inner, inner]
    detail = extend(detail, padding)
    omega = pb.texel_solid_angles(size, padding)
    detail_s = time.perf_counter() - t0
    out = np.zeros((2, ss.size, 3))
    info["table_size"] = size + 2 * padding
    info["padding"] = padding
    info["components"] = [
        {"order": c.order, "width": c.width, "weight": c.weight, "energy_share": float(a)}
        for c, a in zip(mix.components, shares, strict=True)
    ]
    info["fit_l1"] = mix.l1
    info["fit_roughness"] = mix.fitted_roughness
    build_s = 0.0
    filter_s = 0.0
    for face in (pb.FRONT, pb.BACK):
        image = np.concatenate([detail[face] * omega[..., None], omega[..., None]], axis=-1)
        image32 = np.ascontiguousarray(image, dtype=np.float32)
        tables: dict[int, SatTable] = {}
        for order in mix.orders:
            w_max = max(int(k.floor_width.max()) + 1 for k in kernels if k.order == order)
            w_max = min(w_max, image32.shape[0] // order)
            tb = time.perf_counter()
            plan: EncodingPlan = plan_encoding(image32, order, encoding, w_max, TABLE_PRECISION)
            tables[order] = backend.build(image32, plan)
            build_s += time.perf_counter() - tb
        tf = time.perf_counter()
        for kernel, share in zip(kernels, shares, strict=True):
            table = tables[kernel.order]
            lo = sat_filter(table, kernel.rows, kernel.cols, kernel.floor_width)
            hi = sat_filter(table, kernel.rows, kernel.cols, kernel.floor_width + 1)
            f = kernel.fraction[:, None]
            value = lo * (1.0 - f) + hi * f
            out[face] += share * value[:, :3] / value[:, 3:4]
        filter_s += time.perf_counter() - tf
    info["timings"] = {"detail_faces": detail_s, "tables": build_s, "filter": filter_s}
    return out


@ignore_underflow
def compute_level(
    env: Environment,
    spec: LevelSpec,
    backend: Any = None,
    encoding: str = "wrap",
    faces_needed: bool = True,
) -> Level:
    """Prefiltered radiance of one level (module docstring).

    ``faces_needed`` False (a cube-only bake): ``sat`` and ``brute`` levels skip what only the
    dual-paraboloid faces use — the lights at the face texels, and a brute level's faces, which
    :func:`level_cube` evaluates at the cube texels itself; ``Level.faces`` is then empty.
    """
    size = spec.size
    info: dict[str, Any] = {"method": spec.method}
    if not faces_needed and spec.method in ("brute", "sh"):
        lights = env.lights.binned(max(size, LIGHT_BIN_MIN)) if size < env.size else env.lights
        info["lights"] = lights.count
        level = Level(spec, np.zeros((2, 0, 0, 3), np.float32), OUTPUT_PADDING, info)
        level.rest, level.lights = np.zeros((2, 0, 0, 3)), lights
        return level
    if spec.method == "face":
        faces = env.faces
        if not faces_needed and size > env.size:  # reduced working faces: the cube comes from
            return Level(spec, np.zeros((2, 0, 0, 3), np.float32), OUTPUT_PADDING, info)  # source
        if env.size == size:
            p0 = env.padding - OUTPUT_PADDING
            data = np.asarray(faces.data[:, p0 : p0 + size + 2, p0 : p0 + size + 2], np.float32)
        else:
            interior = downsample(np.asarray(faces.data, np.float64), env.size, env.padding, size)
            data = extend(interior, OUTPUT_PADDING).astype(np.float32)
        return Level(spec, np.ascontiguousarray(data), OUTPUT_PADDING, info)
    if spec.method == "paper":
        return _paper_level(env, spec, backend, encoding, info)
    s, t, dirs, computed = _output_grid(size)
    rest = np.zeros((2, *s.shape, 3))
    lobe = spec.lobe
    lights = env.lights.binned(max(size, LIGHT_BIN_MIN)) if size < env.size else env.lights
    info["lights"] = lights.count
    plain = None
    if spec.method == "sat":
        bands = lobe.funk_hecke(env.lmax)[band_index(env.lmax)][:, None]
        both = sh_evaluate_faces(
            np.concatenate([env.sh, env.sh * bands], axis=1), size, OUTPUT_PADDING
        )
        plain, smooth = both[..., :3], both[..., 3:]
    if spec.method == "sh":
        rest[:] = sh_evaluate_faces(_prefiltered_sh(env, lobe), size, OUTPUT_PADDING)
    for face in (pb.FRONT, pb.BACK):
        if spec.method == "brute":
            rest[face][computed] = brute_residual(env, dirs[face][computed], lobe)
        elif spec.method == "sat":
            assert plain is not None
            rest[face][computed] = smooth[face][computed]
    if spec.method == "sat":
        if backend is None:
            raise ValueError("a sat level needs a backend to build its tables")
        assert plain is not None
        detail = _detail_sat(env, spec, backend, encoding, plain, s, t, computed, info)
        for face in (pb.FRONT, pb.BACK):
            rest[face][computed] += detail[face]
    if spec.method != "sh":  # (sh levels are exact at every texel, corners included)
        _fill_outside(rest, computed, size)
    if faces_needed:
        lit = lights_term(lights, dirs, lobe)  # exact at every texel, corners included
        level = Level(spec, (rest + lit).astype(np.float32), OUTPUT_PADDING, info)
    else:
        level = Level(spec, np.zeros((2, 0, 0, 3), np.float32), OUTPUT_PADDING, info)
    level.rest = rest
    level.lights = lights
    return level


def cube_level_size(spec: LevelSpec, base: int) -> int:
    """Cube face size of a level: ``max(N_k / 2, S_0 / 2^k)`` (``S_0`` = ``base``, level 0's).

    ``N_k / 2`` matches the cube's face-centre texel to the level's paraboloid rim texel; the
    second term makes level k exactly mip k of a ``S_0`` mip chain (glTF's roughness-per-mip
    layout), so engine files copy the levels instead of upsampling them.
    """
    return max(cube_size(spec.size), base >> spec.index)


@ignore_underflow
def level_cube(env: Environment, level: Level, size: int, source: Any = None) -> np.ndarray:
    """GL cube faces ``[6, S, S, 3]`` of a level (``satbake.geometry.cube``).

    ``face`` levels: footprint averages of ``source`` (a probe) when given, else 3 x 3
    sub-sampled reads of the level's faces; ``brute`` levels and the lights of ``sat`` levels are
    evaluated at the cube texels themselves; only the smooth + detail part of a ``sat`` level (and
    a ``paper`` level) is resampled from the dual-paraboloid faces.
    """
    method = level.spec.method
    if method == "face":
        if source is not None:
            return to_cube(source, size)
        return cube.from_dual_paraboloid(level.faces, level.padding, size, 3)
    if method == "paper" or level.rest is None or level.lights is None:
        return cube.from_dual_paraboloid(level.faces, level.padding, size, 1)
    dirs = cube.texel_directions(size)
    lit = lights_term(level.lights, dirs, level.spec.lobe)
    if method == "brute":
        rest = brute_residual(env, dirs, level.spec.lobe)
    elif method == "sh":
        rest = sh_evaluate_cube(_prefiltered_sh(env, level.spec.lobe), size)
    else:
        rest = cube.from_dual_paraboloid(level.rest, level.padding, size, 1).astype(np.float64)
    return np.ascontiguousarray(rest + lit, dtype=np.float32)


@ignore_underflow
def paper_sigma(lobe: Lobe) -> float:
    """Per-axis standard deviation of the lobe in pole s-units, ``sqrt(E[tan^2(theta / 2)] / 2)``
    (finite for every lobe here: all vanish beyond 90 degrees)."""
    theta, weight = _quadrature(400)
    mass = lobe.weight(np.cos(theta)) * weight
    return float(np.sqrt(0.5 * (mass @ np.tan(theta / 2.0) ** 2) / mass.sum()))


def _paper_level(
    env: Environment, spec: LevelSpec, backend: Any, encoding: str, info: dict[str, Any]
) -> Level:
    """Hensley et al.'s filter: one order-2 (Bartlett) SAT lookup of the *radiance* faces per
    texel, width variance-matched to the lobe (``sigma (1 + r^2) N / 2`` texels,
    ``w = sqrt(6 sigma_tex^2 + 1)``, floor/ceil blended), no solid-angle weighting, no
    decomposition.  The baseline the ``auto`` method is measured against."""
    if backend is None:
        raise ValueError("a paper level needs a backend to build its tables")
    size = spec.size
    sigma = paper_sigma(spec.lobe)
    c = pb.coordinates(size, OUTPUT_PADDING)
    t, s = np.meshgrid(c, c, indexing="ij")
    texels = sigma * (1.0 + s * s + t * t) * size / 2.0
    width = np.sqrt(6.0 * texels**2 + 1.0)
    w0 = np.floor(width).astype(np.int64)
    frac = width - w0
    padding = padding_for(2, int(w0.max()) + 1) + 1
    full = np.asarray(env.faces.data, dtype=np.float64)
    image = extend(downsample(full, env.size, env.padding, size), padding)
    rows, cols = np.mgrid[0 : size + 2, 0 : size + 2]
    rows, cols = rows.ravel() + padding - OUTPUT_PADDING, cols.ravel() + padding - OUTPUT_PADDING
    out = np.empty((2, size + 2, size + 2, 3))
    for face in (pb.FRONT, pb.BACK):
        img = np.ascontiguousarray(image[face], dtype=np.float32)
        table = backend.build(img, plan_encoding(img, 2, encoding, int(w0.max()) + 1))
        lo = sat_filter(table, rows, cols, w0.ravel())
        hi = sat_filter(table, rows, cols, w0.ravel() + 1)
        f = frac.ravel()[:, None]
        out[face] = (lo * (1.0 - f) + hi * f).reshape(size + 2, size + 2, 3)
    info.update(padding=padding, table_size=size + 2 * padding, sigma=sigma)
    return Level(spec, out.astype(np.float32), OUTPUT_PADDING, info)


def build_chain(
    env: Environment,
    specs: list[LevelSpec],
    backend: Any = None,
    encoding: str = "wrap",
    faces_needed: bool = True,
) -> list[Level]:
    """Every level of the chain, with per-level timings in ``Level.info["seconds"]``
    (``faces_needed``: :func:`compute_level`)."""
    levels = []
    for spec in specs:
        start = time.perf_counter()
        level = compute_level(env, spec, backend, encoding, faces_needed)
        level.info["seconds"] = time.perf_counter() - start
        levels.append(level)
    return levels


# --------------------------------------------------------------------------------------------
# The irradiance outputs.

IRRADIANCE_SIZE = 32  # dual-paraboloid irradiance faces (cube: 16)
