"""Roughness -> angular lobe (GGX split sum, Phong, clamped cosine) and its fitted SAT mixture.

A *lobe* is a rotationally symmetric weight ``w(c)`` per unit solid angle, ``c = R . l`` the cosine
of the angle between the lobe axis R and the light direction l (``conventions.md`` section 5):

* ``ggx``:    ``D_GGX(h; alpha) max(c, 0)`` with n = v = R, so ``n . h = sqrt((1 + c) / 2)``;
  ``alpha = r^2`` for perceptual roughness r.  Zero beyond 90 degrees.
* ``phong``:  ``max(c, 0)^n`` (the paper's mode) with ``n = 1 / (2 alpha^2) - 1/2`` (Walter et al.
  2007's Beckmann <-> Blinn-Phong ``n_h = 2 / alpha^2 - 2``, and ``n_p = n_h / 4``; sat-math 8.3).
* ``cosine``: ``max(c, 0)``: the irradiance lobe; prefiltering with it gives ``E / pi``.

``r = 0`` is the delta lobe (the unfiltered face).  Every lobe knows its integral (analytic), its
energy quantile cones (``cone(q)``: the angle holding fraction q of the lobe's energy) and its
Funk-Hecke (Legendre) coefficients ``Lambda_l`` (normalised, ``Lambda_0 = 1``), with which a
spherical-harmonic signal is prefiltered exactly: ``(w * f)_lm = Lambda_l f_lm``.

**The mixture fit** (``docs/chains.md``).  On the dual-paraboloid face, a lobe centred at the face
pole is, per unit solid angle, the function ``T(s, t) = w(cos theta)`` with ``tan(theta / 2) = |(s,
t)|``.  It is approximated by a sum of separable B-spline kernels (SAT filters of order 2: tent,
order 3: quadratic B-spline), each normalised over (s, t) area::

    K(s, t) = sum_i a_i beta_(n_i)(s / w_i) beta_(n_i)(t / w_i) / w_i^2

``w_i`` is the box width of component i in pole (s, t) units, stored relative to the lobe's median
radius ``s50 = tan(theta_50 / 2)``.  The fit: weighted least squares on a graded 2-D grid (weights
``J dA / (T + 1e-3 max T)``: relative accuracy out into the tails), non-negative weights, greedy
forward selection of up to :data:`MAX_COMPONENTS` components from a dictionary of widths
``s50 2^(k / 4)`` and both orders, then coordinate refinement of the widths.  The residual
reported is ``L1 = int |K - T| dOmega / int T dOmega`` (the fraction of the lobe's energy
misplaced).  :data:`STORED_FITS` holds the result on a roughness grid (regenerate with
``python -m satbake.prefilter.lobes``); :func:`mixture` picks the nearest grid roughness and
scales the widths by the lobe's own ``s50`` (the shapes are nearly scale invariant below
r = 0.5).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any, TypeVar

import numpy as np

from satbake import native
from satbake.settings import CHAIN_LOBES

__all__ = [
    "KIND_COSINE",
    "KIND_GGX",
    "KIND_PHONG",
    "LOBES",
    "MAX_COMPONENTS",
    "STORED_FITS",
    "Component",
    "Lobe",
    "Mixture",
    "bspline",
    "fit_mixture",
    "lobe_sums",
    "mixture",
]

LOBES = (*CHAIN_LOBES, "cosine")  # the chains' lobes and the irradiance lobe
MAX_COMPONENTS = 5
FIT_GRID = tuple(round(0.05 * k, 2) for k in range(1, 21))  # roughness grid of STORED_FITS

# Lobe kinds of the compiled kernels (``native/lobes.hpp``; weights per unit solid angle,
# unnormalised), as :attr:`Lobe.kind_code` names them.
KIND_GGX = 0  # D_GGX(h; alpha) max(c, 0) with n.h = sqrt((1 + c) / 2)   (param = alpha)
KIND_PHONG = 1  # max(c, 0)^n                                              (param = n)
KIND_COSINE = 2  # max(c, 0): irradiance                                   (param unused)
_KIND_CODES = {"ggx": KIND_GGX, "phong": KIND_PHONG, "cosine": KIND_COSINE}

_F = TypeVar("_F", bound=Callable[..., Any])


def ignore_underflow(function: _F) -> _F:
    """Run ``function`` with float underflow ignored: the tails of sharp lobes flush to 0, which
    is the right value (callers may run under ``np.seterr(all="raise")``)."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with np.errstate(under="ignore"):
            return function(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


@lru_cache(maxsize=4)
def gauss_legendre(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes (ascending) and weights on [-1, 1], as ``numpy``'s ``leggauss``.

    By Newton's method on ``P_n`` from the asymptotic first guesses ``cos(pi (i - 1/4) /
    (n + 1/2))`` (quadratic convergence; a fixed 100-step cap), not by ``leggauss``'s
    eigenproblem, which goes through multi-threaded BLAS: with other processes on the cores,
    its spinning threads made one 400-point rule take 1.7 s instead of a few milliseconds.
    """
    i = np.arange(1, points + 1)
    x = np.cos(np.pi * (i - 0.25) / (points + 0.5))
    for _ in range(100):
        p_prev, p = np.ones_like(x), x.copy()
        for j in range(2, points + 1):
            p_prev, p = p, ((2 * j - 1) * x * p - (j - 1) * p_prev) / j
        derivative = points * (x * p - p_prev) / (x * x - 1.0)
        step = p / derivative
        x = x - step
        if np.max(np.abs(step)) < 1e-15:
            break
    p_prev, p = np.ones_like(x), x.copy()
    for j in range(2, points + 1):
        p_prev, p = p, ((2 * j - 1) * x * p - (j - 1) * p_prev) / j
    derivative = points * (x * p - p_prev) / (x * x - 1.0)
    weights = 2.0 / ((1.0 - x * x) * derivative * derivative)
    return x[::-1].copy(), weights[::-1].copy()


@lru_cache(maxsize=4)
def _quadrature(points: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Nodes theta in [0, pi/2] and weights of ``int f(theta) sin(theta) dtheta`` (graded at 0)."""
    x, w = gauss_legendre(points)
    u = 0.5 * (x + 1.0)
    theta = 0.5 * math.pi * u**3
    weight = 0.5 * w * 1.5 * math.pi * u**2 * np.sin(theta)
    return theta, weight


@lru_cache(maxsize=256)
def _sh_tail(kind: str, roughness: float, lmax: int) -> float:
    """:meth:`Lobe.sh_tail`: the lobe's own quadrature on ``[0, pi / 2]`` (where it lives) and a
    Gauss-Legendre rule in ``c`` on ``[-1, 0]`` (where only the series is non-zero)."""
    lobe = Lobe(kind, roughness)
    theta, weight = _quadrature(400)
    upper_c = np.cos(theta)
    x, w = gauss_legendre(400)
    lower_c, lower_w = 0.5 * (x - 1.0), 0.5 * w  # c in [-1, 0], weights of dc
    density = lobe.weight(upper_c) / (2.0 * math.pi * float(lobe.weight(upper_c) @ weight))
    coef = (2.0 * np.arange(lmax + 1) + 1.0) / (4.0 * math.pi) * lobe.funk_hecke(lmax)
    upper = np.abs(density - np.polynomial.legendre.legval(upper_c, coef)) @ weight
    lower = np.abs(np.polynomial.legendre.legval(lower_c, coef)) @ lower_w
    return float(2.0 * math.pi * (upper + lower))


@dataclass(frozen=True)
class Lobe:
    """A prefiltering lobe: ``kind`` in :data:`LOBES`, perceptual ``roughness`` in [0, 1]."""

    kind: str
    roughness: float

    def __post_init__(self) -> None:
        if self.kind not in LOBES:
            raise ValueError(f"lobe must be one of {', '.join(LOBES)}, not {self.kind!r}")
        if not 0.0 <= self.roughness <= 1.0:
            raise ValueError(f"roughness must be in [0, 1], not {self.roughness}")

    @property
    def alpha(self) -> float:
        """GGX alpha = r^2."""
        return self.roughness * self.roughness

    @property
    def is_delta(self) -> bool:
        """True for r = 0 (GGX / Phong): the lobe is a delta, the level is the unfiltered face."""
        return self.kind != "cosine" and self.roughness == 0.0

    @property
    def exponent(self) -> float:
        """Phong exponent ``n = 1 / (2 alpha^2) - 1/2`` (clamped at 0); 1 for the cosine lobe."""
        if self.kind == "cosine":
            return 1.0
        if self.alpha == 0.0:
            return math.inf
        return max(0.0, 0.5 / (self.alpha * self.alpha) - 0.5)

    @property
    def kind_code(self) -> int:
        """Lobe code of the compiled kernels: :data:`KIND_GGX`, :data:`KIND_PHONG` or
        :data:`KIND_COSINE`."""
        return _KIND_CODES[self.kind]

    @property
    def parameter(self) -> float:
        """GGX alpha or the Phong exponent, as :func:`lobe_sums` takes it."""
        return self.alpha if self.kind == "ggx" else self.exponent

    def weight(self, c: np.ndarray) -> np.ndarray:
        """Unnormalised weight per steradian at cosine ``c`` (the same as the ground truth's)."""
        c = np.asarray(c, dtype=np.float64)
        pos = np.maximum(c, 0.0)
        with np.errstate(under="ignore"):  # tails of sharp lobes underflow to 0: harmless
            if self.kind == "ggx":
                a2 = self.alpha * self.alpha
                den = 0.5 * (1.0 + c) * (a2 - 1.0) + 1.0
                return np.asarray(np.where(c > 0.0, pos / (den * den), 0.0))
            if self.kind == "phong":
                return np.asarray(np.where(c > 0.0, pos**self.exponent, 0.0))
        return pos

    @cached_property
    def integral(self) -> float:
        """``int w dOmega`` over the sphere (analytic), steradians times the weight's unit."""
        if self.kind == "cosine":
            return math.pi
        if self.kind == "phong":
            return 2.0 * math.pi / (self.exponent + 1.0)
        # GGX: with u = (1 + c) / 2, w dc = 2 (2u - 1) / (1 + b u)^2 du, b = alpha^2 - 1.
        b = self.alpha**2 - 1.0
        if abs(b) < 1e-6:
            return math.pi

        def prim(u: float) -> float:
            return 2.0 / b**2 * math.log1p(b * u) + (2.0 / b + 1.0) / (b * (1.0 + b * u))

        return 4.0 * math.pi * (prim(1.0) - prim(0.5))

    @ignore_underflow
    def cone(self, q: float) -> float:
        """Half-angle (radians) of the cone about R holding the fraction ``q`` of the lobe's energy.

        Cumulative trapezoid rule on 4096 angles graded towards the axis (``theta = pi/2 u^3``),
        then linear interpolation: about 1e-6 relative.
        """
        if self.is_delta:
            return 0.0
        theta = 0.5 * math.pi * np.linspace(0.0, 1.0, 4097) ** 3
        density = self.weight(np.cos(theta)) * np.sin(theta)
        cdf = np.concatenate(
            [[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(theta))]
        )
        return float(np.interp(q * cdf[-1], cdf, theta))

    @cached_property
    def s50(self) -> float:
        """Median radius in face units at the pole, ``tan(theta_50 / 2)``: the fit's width scale."""
        return math.tan(0.5 * self.cone(0.5))

    @ignore_underflow
    def funk_hecke(self, lmax: int) -> np.ndarray:
        """``Lambda_l = int w P_l(c) dOmega / int w dOmega`` for l = 0..lmax (float64)."""
        if self.is_delta:
            return np.ones(lmax + 1)
        theta, weight = _quadrature(400)
        c = np.cos(theta)
        mass = self.weight(c) * weight
        out = np.empty(lmax + 1)
        p_prev, p = np.ones_like(c), c
        out[0] = 1.0
        if lmax >= 1:
            out[1] = float(mass @ c / mass.sum())
        for l in range(2, lmax + 1):
            p_prev, p = p, ((2 * l - 1) * c * p - (l - 1) * p_prev) / l
            out[l] = float(mass @ p / mass.sum())
        return out

    @ignore_underflow
    def sh_tail(self, lmax: int) -> float:
        """``int |f - f_lmax| dOmega``: the L1 norm of the part of the normalised lobe ``f`` above
        band ``lmax`` (``f_lmax`` = its Funk-Hecke series to ``lmax``).  Prefiltering a signal
        ``D`` by the lobe's bands above ``lmax`` is off by at most ``sh_tail x max |D|``: the bound
        behind the chain's ``sh`` levels (satbake.prefilter.chain).  1 for a delta."""
        if self.is_delta:
            return 1.0
        return _sh_tail(self.kind, self.roughness, lmax)

    def label(self) -> str:
        return f"{self.kind} r={self.roughness:.3f}"


def lobe_sums(
    queries: np.ndarray,
    dirs: np.ndarray,
    values: np.ndarray,
    kind: int,
    param: float,
    omega: np.ndarray | None = None,
) -> np.ndarray:
    """Lobe-weighted sums over points: ``sum_k w(q . d_k) v_k`` per lobe axis ``q``, float64.

    ``queries [Q, 3]`` lobe axes, ``dirs [K, 3]`` unit point directions, ``values [K, 3]``;
    ``w`` the unnormalised weight of lobe ``kind`` (``KIND_*``) with ``param``
    (:attr:`Lobe.parameter`).  Points behind the lobe (``q . d_k <= 0``) are skipped.  Returns
    ``[Q, 3]``, or with ``omega [K]`` (solid angles) ``[Q, 4]``: the value sums and then
    ``sum_k w Omega_k`` (the quadrature of the lobe itself).  Compiled, parallel over the queries;
    each query is summed sequentially in point order, so results do not depend on the thread
    count.  The shared point sum of the lights (:func:`satbake.prefilter.diffuse.lights_term`)
    and of the ground truth (:mod:`satbake.check.groundtruth`).
    """
    q = np.ascontiguousarray(np.asarray(queries, dtype=np.float64).reshape(-1, 3))
    points = np.ascontiguousarray(dirs, dtype=np.float64)
    weighted = np.ascontiguousarray(values, dtype=np.float64)
    point_omega = np.zeros(points.shape[0]) if omega is None else omega
    point_omega = np.ascontiguousarray(point_omega, dtype=np.float64)
    out = np.empty((q.shape[0], 4))
    native.load("groundtruth").lobe_sums(
        q, points, weighted, point_omega, int(kind), float(param), out
    )
    return out if omega is not None else out[:, :3]


# --------------------------------------------------------------------------------------------
# Mixtures of SAT kernels.


def bspline(order: int, x: np.ndarray) -> np.ndarray:
    """Cardinal B-spline of ``order`` 1-3 (box, tent, quadratic) of unit box width, centred."""
    x = np.abs(np.asarray(x, dtype=np.float64))
    if order == 1:
        return (x < 0.5).astype(np.float64)
    if order == 2:
        return np.maximum(1.0 - x, 0.0)
    if order == 3:
        return np.where(x < 0.5, 0.75 - x * x, np.where(x < 1.5, 0.5 * (1.5 - x) ** 2, 0.0))
    raise ValueError(f"order must be 1, 2 or 3, not {order}")


@dataclass(frozen=True)
class Component:
    """One SAT kernel of a mixture: ``order`` (2 or 3) and box ``width`` (pole s-units)."""

    order: int
    width: float
    weight: float

    def sigma(self) -> float:
        """Per-axis standard deviation of the continuous kernel, ``width sqrt(order / 12)``."""
        return self.width * math.sqrt(self.order / 12.0)


@dataclass(frozen=True)
class Mixture:
    """A fitted sum of SAT kernels for one lobe (widths in pole s-units, weights summing to 1).

    ``weights`` are per-component filter weights in the pole fit; ``l1`` the fit's residual.
    """

    lobe: Lobe
    components: tuple[Component, ...]
    l1: float
    fitted_roughness: float

    @property
    def orders(self) -> tuple[int, ...]:
        return tuple(sorted({c.order for c in self.components}))

    @ignore_underflow
    def energy_shares(self) -> np.ndarray:
        """Each component's share of the lobe's solid-angle integral at the pole (sums to 1)."""
        grid = _FitGrid(self.lobe)
        mass = np.array(
            [c.weight * grid.solid_angle_mass(c.order, c.width) for c in self.components]
        )
        return np.asarray(mass / mass.sum())

    def kernel(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The mixture at pole coordinates, per unit (s, t) area (unnormalised over solid angle)."""
        return np.asarray(
            sum(c.weight * _component(c.order, c.width, s, t) for c in self.components)
        )


def _component(order: int, width: float, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.asarray(bspline(order, s / width) * bspline(order, t / width) / (width * width))


class _FitGrid:
    """Graded tensor grid over the pole chart, the target lobe and its solid-angle measure."""

    EXTENT = 1.25  # s-units (about 103 degrees at the pole): the widest support allowed
    POINTS = 241

    @ignore_underflow
    def __init__(self, lobe: Lobe) -> None:
        scale = max(lobe.s50, 1e-4)
        t = np.linspace(-1.0, 1.0, self.POINTS)
        # g = E sinh(a t) / sinh(a), with a such that the spacing at the axis is ~ s50 / 6.
        ratio = min(1.0, scale / 6.0 * (self.POINTS - 1) / (2.0 * self.EXTENT))
        lo, hi = 1e-6, 60.0
        for _ in range(100):  # bisection on a / sinh(a) = ratio (decreasing in a)
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mid / math.sinh(mid) > ratio else (lo, mid)
        a = 0.5 * (lo + hi)
        g = self.EXTENT * np.sinh(a * t) / math.sinh(a)
        gw = np.gradient(g)
        self.s, self.t = np.meshgrid(g, g, indexing="xy")
        r2 = self.s**2 + self.t**2
        self.area = np.outer(gw, gw)
        self.jacobian = 4.0 / (1.0 + r2) ** 2
        self.target = lobe.weight((1.0 - r2) / (1.0 + r2))
        self.measure = self.jacobian * self.area
        self.scale = scale

    def column(self, order: int, width: float) -> np.ndarray:
        return _component(order, width, self.s, self.t).ravel()

    def solid_angle_mass(self, order: int, width: float) -> float:
        return float(np.sum(_component(order, width, self.s, self.t) * self.measure))

    def l1(self, kernel: np.ndarray) -> float:
        target = self.target.ravel()
        m = self.measure.ravel()
        total = float(target @ m)
        k = kernel * total / float(kernel @ m)
        return float(np.abs(k - target) @ m / total)


def _nnls(gram: np.ndarray, rhs: np.ndarray, max_iter: int = 200) -> np.ndarray:
    """Non-negative least squares from the normal equations ``gram = A^T A``, ``rhs = A^T b``.

    Lawson & Hanson's (1974) active-set method, which only ever needs these two.
    """
    n = gram.shape[0]
    passive = np.zeros(n, dtype=bool)
    x = np.zeros(n)
    gradient = rhs - gram @ x
    for _ in range(max_iter):
        free = np.where(passive, -np.inf, gradient)
        if passive.all() or np.max(free) <= 1e-12 * (np.max(np.abs(rhs)) + 1e-300):
            break
        passive[int(np.argmax(free))] = True
        while True:
            z = np.zeros(n)
            idx = np.flatnonzero(passive)
            z[idx] = np.linalg.lstsq(gram[np.ix_(idx, idx)], rhs[idx], rcond=None)[0]
            if np.all(z[idx] > 0.0):
                x = z
                break
            neg = passive & (z <= 0.0)
            step = np.min(x[neg] / (x[neg] - z[neg]))
            x = x + step * (z - x)
            passive &= x > 1e-15
            x[~passive] = 0.0
        gradient = rhs - gram @ x
    return x


class _Solver:
    """Weighted least squares of mixtures on one grid, with cached component columns."""

    def __init__(self, grid: _FitGrid) -> None:
        self.grid = grid
        target = grid.target.ravel()
        self.sqrt_w = np.sqrt(grid.measure.ravel() / (target + 1e-3 * target.max()))
        self.wtarget = target * self.sqrt_w
        self._cols: dict[tuple[int, float], np.ndarray] = {}

    def column(self, comp: tuple[int, float]) -> np.ndarray:
        if comp not in self._cols:
            self._cols[comp] = self.grid.column(*comp)
        return self._cols[comp]

    def solve(self, comps: list[tuple[int, float]]) -> tuple[np.ndarray, float]:
        """NNLS weights of ``comps`` and the resulting L1 residual."""
        matrix = np.stack([self.column(c) for c in comps], axis=1)
        weighted = matrix * self.sqrt_w[:, None]
        x = _nnls(weighted.T @ weighted, weighted.T @ self.wtarget)
        if not np.any(x > 0):
            return x, math.inf
        return x, self.grid.l1(matrix @ x)


@ignore_underflow
def fit_mixture(
    lobe: Lobe, max_components: int = MAX_COMPONENTS, orders: tuple[int, ...] = (2, 3)
) -> Mixture:
    """Fit a SAT-kernel mixture to ``lobe`` (module docstring); deterministic, a few seconds."""
    if lobe.is_delta:
        raise ValueError("a delta lobe (r = 0) has no kernel mixture: it is the unfiltered face")
    grid = _FitGrid(lobe)
    solver = _Solver(grid)
    dictionary = [
        (n, grid.scale * 2.0 ** (k / 4.0))
        for n in orders
        for k in range(-8, 33)
        if n * grid.scale * 2.0 ** (k / 4.0) / 2.0 <= grid.EXTENT
    ]
    chosen: list[tuple[int, float]] = []
    best = math.inf
    for _ in range(max_components):
        trial = [(solver.solve([*chosen, d])[1], d) for d in dictionary if d not in chosen]
        l1, pick = min(trial, key=lambda item: item[0])
        if l1 >= best * (1.0 - 1e-3):
            break
        chosen.append(pick)
        best = l1
    for _ in range(3):  # coordinate refinement of the widths
        for i in range(len(chosen)):
            for factor in (2.0**0.125, 2.0**-0.125, 2.0**0.0625, 2.0**-0.0625):
                order, width = chosen[i]
                if order * width * factor / 2.0 > grid.EXTENT:
                    continue
                trial_set = [*chosen[:i], (order, width * factor), *chosen[i + 1 :]]
                l1 = solver.solve(trial_set)[1]
                if l1 < best:
                    best, chosen = l1, trial_set
    x, best = solver.solve(chosen)
    keep = x > 0
    total = float(x[keep].sum())
    components = tuple(
        Component(n, w, float(xi) / total)
        for (n, w), xi, k in zip(chosen, x, keep, strict=True)
        if k
    )
    components = tuple(sorted(components, key=lambda c: (c.width * math.sqrt(c.order), c.order)))
    return Mixture(lobe, components, best, lobe.roughness)


def _stored(
    lobe_kind: str, roughness: float
) -> tuple[float, tuple[tuple[int, float, float], ...], float]:
    table = STORED_FITS[lobe_kind]
    grid_r = min(table, key=lambda r: (abs(r - roughness), -r))
    comps, l1 = table[grid_r]
    return grid_r, comps, l1


def mixture(lobe: Lobe) -> Mixture:
    """The stored fit for ``lobe``: nearest grid roughness, widths scaled by the lobe's own s50."""
    if lobe.is_delta:
        raise ValueError("a delta lobe (r = 0) has no kernel mixture: it is the unfiltered face")
    kind = "phong" if lobe.kind == "cosine" else lobe.kind
    roughness = 1.0 if lobe.kind == "cosine" else lobe.roughness
    grid_r, comps, l1 = _stored(kind, roughness)
    scale = lobe.s50
    return Mixture(lobe, tuple(Component(n, rel * scale, a) for n, rel, a in comps), l1, grid_r)


def _format(
    table: dict[str, dict[float, tuple[tuple[tuple[int, float, float], ...], float]]],
) -> str:
    lines = [
        "STORED_FITS: dict[str, dict[float, tuple[tuple[tuple[int, float, float], ...], float]]]"
        " = {"
    ]
    for kind, rows in table.items():
        lines.append(f'    "{kind}": {{')
        for r, (comps, l1) in rows.items():
            lines.append(f"        {r}: (")
            lines.append("            (")
            lines += [f"                ({n}, {w:.6f}, {a:.6f})," for n, w, a in comps]
            lines.append("            ),")
            lines.append(f"            {l1:.5f},")
            lines.append("        ),")
        lines.append("    },")
    lines.append("}")
    return "\n".join(lines)


def _regenerate() -> str:
    """Python source of :data:`STORED_FITS` (run ``python -m satbake.prefilter.lobes`` and paste
    it)."""
    table: dict[str, dict[float, tuple[tuple[tuple[int, float, float], ...], float]]] = {}
    for kind in ("ggx", "phong"):
        table[kind] = {}
        for r in FIT_GRID:
            lobe = Lobe(kind, r)
            fit = fit_mixture(lobe)
            comps = tuple(
                (c.order, round(c.width / lobe.s50, 6), round(c.weight, 6)) for c in fit.components
            )
            table[kind][r] = (comps, round(fit.l1, 5))
    return _format(table)


# Generated by ``python -m satbake.prefilter.lobes`` (see fit_mixture): roughness ->
# ((order, width / s50, weight), ...), L1 residual.
STORED_FITS: dict[str, dict[float, tuple[tuple[tuple[int, float, float], ...], float]]] = {
    "ggx": {
        0.05: (
            (
                (3, 0.805245, 0.208651),
                (3, 1.542211, 0.465498),
                (2, 3.363586, 0.174377),
                (3, 4.756828, 0.118763),
                (3, 11.814609, 0.032711),
            ),
            0.04210,
        ),
        0.1: (
            (
                (3, 0.805245, 0.207905),
                (3, 1.542211, 0.465744),
                (2, 3.363586, 0.175939),
                (3, 4.756828, 0.117249),
                (3, 11.313708, 0.033163),
            ),
            0.04122,
        ),
        0.15: (
            (
                (3, 0.840896, 0.222739),
                (3, 1.542211, 0.435391),
                (2, 3.220981, 0.176949),
                (3, 4.555155, 0.128589),
                (3, 10.834044, 0.036333),
            ),
            0.03846,
        ),
        0.2: (
            (
                (3, 0.840896, 0.215940),
                (3, 1.542211, 0.439136),
                (2, 3.220981, 0.170479),
                (3, 4.362031, 0.132584),
                (3, 9.934862, 0.041861),
            ),
            0.03552,
        ),
        0.25: (
            (
                (3, 0.840896, 0.209174),
                (2, 1.542211, 0.121142),
                (3, 1.756252, 0.379641),
                (2, 3.668016, 0.181407),
                (3, 6.168843, 0.108636),
            ),
            0.03243,
        ),
        0.3: (
            (
                (3, 0.805245, 0.162335),
                (2, 1.414214, 0.109710),
                (3, 1.681793, 0.414015),
                (2, 3.512504, 0.183828),
                (3, 5.417022, 0.130112),
            ),
            0.02857,
        ),
        0.35: (
            (
                (3, 0.805245, 0.146087),
                (2, 1.414214, 0.078513),
                (3, 1.610490, 0.427000),
                (2, 3.363586, 0.199491),
                (3, 4.967431, 0.148908),
            ),
            0.02436,
        ),
        0.4: (
            (
                (3, 0.840896, 0.150573),
                (2, 1.476826, 0.091775),
                (3, 1.681793, 0.416931),
                (2, 3.363586, 0.165131),
                (3, 4.362031, 0.175589),
            ),
            0.02101,
        ),
        0.45: (
            (
                (3, 0.878126, 0.148313),
                (2, 1.542211, 0.083870),
                (3, 1.681793, 0.392499),
                (2, 3.220981, 0.209281),
                (2, 4.967431, 0.166036),
            ),
            0.01651,
        ),
        0.5: (
            (
                (3, 0.878126, 0.125730),
                (2, 1.542211, 0.072552),
                (3, 1.681793, 0.421244),
                (2, 3.220981, 0.198270),
                (2, 4.362031, 0.182203),
            ),
            0.01531,
        ),
        0.55: (
            (
                (3, 0.771105, 0.045999),
                (3, 1.189207, 0.173321),
                (3, 1.756252, 0.399018),
                (2, 3.220981, 0.222366),
                (2, 4.000000, 0.159295),
            ),
            0.01411,
        ),
        0.6: (
            (
                (3, 0.648420, 0.011875),
                (3, 1.090508, 0.152266),
                (3, 1.756252, 0.433189),
                (2, 2.483716, 0.048369),
                (2, 3.363586, 0.354301),
            ),
            0.01546,
        ),
        0.65: (
            (
                (3, 0.738413, 0.018558),
                (3, 1.189207, 0.166823),
                (3, 1.915207, 0.473811),
                (2, 2.953652, 0.250469),
                (2, 3.363586, 0.090339),
            ),
            0.01651,
        ),
        0.7: (
            (
                (3, 0.648420, 0.005218),
                (3, 1.044274, 0.120530),
                (3, 2.088548, 0.863484),
                (2, 2.593679, 0.010768),
            ),
            0.02176,
        ),
        0.75: (
            (
                (3, 0.805245, 0.034604),
                (2, 1.138789, 0.019760),
                (3, 2.000000, 0.945635),
            ),
            0.02382,
        ),
        0.8: (
            (
                (2, 0.805245, 0.032206),
                (3, 2.000000, 0.967794),
            ),
            0.02913,
        ),
        0.85: (
            ((3, 2.000000, 1.000000),),
            0.03618,
        ),
        0.9: (
            ((3, 2.000000, 1.000000),),
            0.03934,
        ),
        0.95: (
            ((3, 2.000000, 1.000000),),
            0.05049,
        ),
        1.0: (
            ((3, 2.000000, 1.000000),),
            0.07084,
        ),
    },
    "phong": {
        0.05: (
            (
                (3, 1.241858, 0.123653),
                (2, 1.610490, 0.059987),
                (3, 1.681793, 0.731848),
                (2, 2.828427, 0.064493),
                (2, 3.512504, 0.020020),
            ),
            0.02651,
        ),
        0.1: (
            (
                (3, 1.044274, 0.030335),
                (2, 1.610490, 0.064265),
                (3, 1.610490, 0.774070),
                (2, 2.708511, 0.108487),
                (2, 3.512504, 0.022843),
            ),
            0.02655,
        ),
        0.15: (
            (
                (3, 1.189207, 0.094110),
                (2, 1.610490, 0.074896),
                (3, 1.681793, 0.751387),
                (2, 2.828427, 0.051750),
                (2, 3.363586, 0.027858),
            ),
            0.02646,
        ),
        0.2: (
            (
                (3, 1.000000, 0.025855),
                (2, 1.610490, 0.049881),
                (3, 1.610490, 0.806661),
                (2, 2.828427, 0.104699),
                (2, 3.668016, 0.012904),
            ),
            0.02672,
        ),
        0.25: (
            (
                (3, 1.000000, 0.023175),
                (2, 1.610490, 0.063491),
                (3, 1.610490, 0.778040),
                (2, 2.708511, 0.110825),
                (2, 3.512504, 0.024469),
            ),
            0.02621,
        ),
        0.3: (
            (
                (3, 1.189207, 0.082064),
                (2, 1.610490, 0.073797),
                (3, 1.681793, 0.754430),
                (2, 2.828427, 0.067119),
                (2, 3.512504, 0.022591),
            ),
            0.02590,
        ),
        0.35: (
            (
                (3, 1.090508, 0.044737),
                (2, 1.610490, 0.092525),
                (3, 1.681793, 0.767888),
                (2, 2.828427, 0.070868),
                (2, 3.512504, 0.023982),
            ),
            0.02507,
        ),
        0.4: (
            (
                (3, 0.771105, 0.007947),
                (2, 1.542211, 0.094397),
                (3, 1.681793, 0.804600),
                (2, 2.953652, 0.075665),
                (2, 3.512504, 0.017391),
            ),
            0.02450,
        ),
        0.45: (
            (
                (3, 0.771105, 0.007863),
                (2, 1.610490, 0.080237),
                (3, 1.681793, 0.797822),
                (2, 2.828427, 0.078526),
                (2, 3.363586, 0.035550),
            ),
            0.02266,
        ),
        0.5: (
            (
                (2, 0.677128, 0.003250),
                (2, 1.681793, 0.051702),
                (3, 1.681793, 0.811348),
                (2, 2.828427, 0.108076),
                (2, 3.512504, 0.025623),
            ),
            0.02088,
        ),
        0.55: (
            (
                (2, 0.478802, 0.001194),
                (3, 1.681793, 0.811662),
                (2, 2.708511, 0.187143),
            ),
            0.02124,
        ),
        0.6: (
            (
                (2, 0.594604, 0.002312),
                (2, 1.915207, 0.037095),
                (3, 1.681793, 0.486187),
                (3, 2.000000, 0.474406),
            ),
            0.01968,
        ),
        0.65: (
            (
                (2, 2.088548, 0.287760),
                (3, 1.915207, 0.712240),
            ),
            0.02045,
        ),
        0.7: (
            ((3, 1.915207, 1.000000),),
            0.03767,
        ),
        0.75: (
            ((3, 2.000000, 1.000000),),
            0.06122,
        ),
        0.8: (
            ((2, 2.378414, 1.000000),),
            0.11484,
        ),
        0.85: (
            ((2, 2.483716, 1.000000),),
            0.16778,
        ),
        0.9: (
            ((2, 2.378414, 1.000000),),
            0.23599,
        ),
        0.95: (
            ((2, 2.181015, 1.000000),),
            0.31966,
        ),
        1.0: (
            ((2, 2.088548, 1.000000),),
            0.38611,
        ),
    },
}

if __name__ == "__main__":  # pragma: no cover - maintenance entry point
    print(_regenerate())
