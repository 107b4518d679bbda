"""Bright-light extraction, the environment decomposition, and irradiance.

**Decomposition** (:func:`decompose`; shared by the chains and the irradiance).  The dual-paraboloid
faces ``F`` (``conventions.md`` section 3) are split, texel by texel, into three exact parts::

    F = lights + SH_lmax(residual) + detail

* **lights**: every disc texel whose luminance exceeds ``cap`` gives up its excess (scaled so its
  chroma is kept), ``F_res = F min(1, cap / lum)``.  ``cap = max(threshold x mean luminance, the
  luminance of the max_lights-th brightest texel)``.  Each such texel becomes a point light at its
  centre direction with energy ``(F - F_res) Omega_disc`` (radiance x steradians); lights are
  integrated *exactly* against any lobe (``sum_l w(R . d_l) E_l / int w``).  A 33000 sun is 26
  source texels but 56 % of the sunrise probe's energy: no SAT kernel or SH truncation can carry it.
* **SH**: the residual's real spherical harmonics up to ``lmax`` (projected with exact disc solid
  angles); prefiltered exactly by the lobe's Funk-Hecke coefficients.
* **detail** ``= F_res - SH(F_res)``: what only a spatially varying filter (the SATs) can do.

Every part is linear and sums back to ``F`` exactly, so a constant probe gives a constant output
(no lights, SH_00 only, zero detail) and energy is conserved part by part.  This is the paper's
offset idea generalised to non-constant offsets (its future work; sat-math.md section 2.3): the SAT
only filters what the analytic parts cannot.

**SH** (real, orthonormal, polar axis +Z): :mod:`satbake.prefilter.sh`.

**Irradiance** (reported as ``E / pi``, albedo-1 radiance), methods of :func:`irradiance`:

``brute``       (default) the residual integrated by brute force over 64^2-texel faces (each disc
                texel a point of exact solid angle) + the lights exactly.  Most accurate.
``sh9+lights``  SH order 2 of the residual (Ramamoorthi & Hanrahan 2001) + the lights exactly.
``sh9``         SH order 2 of everything (the classic; rings badly with a sun).
``paper``       Hensley et al.: one large second-order SAT (tent) lookup per normal on the radiance
                faces, width variance-matched to the clamped cosine (sigma_s = 0.337 at the pole,
                x (1 + r^2)), no solid-angle weighting.  Kept as the baseline.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from satbake import native
from satbake.geometry import paraboloid as pb
from satbake.prefilter.lobes import KIND_GGX, Lobe, ignore_underflow, lobe_sums
from satbake.prefilter.sh import (  # noqa: F401 - re-exported: SH used to live here
    band_index,
    sh_basis,
    sh_evaluate,
    sh_evaluate_faces,
    sh_project,
    sh_project_faces,
)
from satbake.sat.backends import Backend
from satbake.sat.tables import plan_encoding
from satbake.settings import DIFFUSE_METHODS, padding_for

if TYPE_CHECKING:
    from satbake.source.faces import Faces

__all__ = [
    "DIFFUSE_METHODS",
    "Environment",
    "Lights",
    "decompose",
    "irradiance",
    "lights_term",
    "sh_basis",
    "sh_json",
]

LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec.709 luminance weights (the default working space)
MAX_LIGHTS = 1024  # decompose: at most this many lights (the brightest texels above the cap)
DETAIL_SH_ORDER = 32  # lmax of the smooth part removed before SAT filtering (1089 coeffs)
BRUTE_SIZE = 64  # face size of the brute-force residual (texel 3.6 degrees at the face centre)
PAPER_SIZE = 64  # face size of the paper's diffuse SAT lookup
PAPER_SIGMA = 0.337  # clamped-cosine standard deviation in pole s-units (sat-math.md 8.1 / 9.2)


# --------------------------------------------------------------------------------------------
# Lights and the decomposition.


@dataclass(frozen=True)
class Lights:
    """Point lights: unit ``dirs [B, 3]`` and ``energy [B, 3]`` (radiance x sr, float64)."""

    dirs: np.ndarray
    energy: np.ndarray

    @property
    def count(self) -> int:
        return int(self.dirs.shape[0])

    def binned(self, size: int) -> Lights:
        """Merge lights falling in one texel of a ``size``-texel face: energy sums, direction is the
        luminance-weighted centroid (renormalised), so the first moment is kept."""
        if self.count == 0:
            return self
        face, s, t = pb.dir_to_face(self.dirs)
        i = np.clip(((s + 1.0) * 0.5 * size).astype(np.int64), 0, size - 1)
        j = np.clip(((t + 1.0) * 0.5 * size).astype(np.int64), 0, size - 1)
        key = (face * size + j) * size + i
        uniq, inverse = np.unique(key, return_inverse=True)
        lum = np.maximum(self.energy @ LUMA, 1e-300)
        energy = np.zeros((uniq.size, 3))
        centroid = np.zeros((uniq.size, 3))
        np.add.at(energy, inverse, self.energy)
        np.add.at(centroid, inverse, self.dirs * lum[:, None])
        centroid /= np.linalg.norm(centroid, axis=1, keepdims=True)
        return Lights(centroid, energy)

    def to_json(self, limit: int = 64) -> list[dict[str, object]]:
        """The brightest ``limit`` lights (after merging per 32^2 texel) as JSON records."""
        merged = self.binned(32)
        order = np.argsort(-(merged.energy @ LUMA))[:limit]
        return [
            {
                "direction": [round(float(v), 7) for v in merged.dirs[k]],
                "energy": [float(v) for v in merged.energy[k]],
            }
            for k in order
        ]


@dataclass(frozen=True)
class Environment:
    """The decomposed environment (module docstring) at the faces' resolution.

    ``faces`` the source faces; ``residual`` float64 ``[2, M, M, 3]`` (faces minus lights, every
    texel, padding included); ``lights``; ``cap`` (luminance); ``sh`` the residual's SH up to
    :data:`DETAIL_SH_ORDER`; ``mean`` the sphere's mean radiance ``[3]``.
    """

    faces: Faces
    residual: np.ndarray
    lights: Lights
    cap: float
    sh: np.ndarray
    mean: np.ndarray

    @property
    def size(self) -> int:
        return self.faces.size

    @property
    def lmax(self) -> int:
        """Order of the smooth part's SH."""
        return math.isqrt(self.sh.shape[0]) - 1

    @property
    def padding(self) -> int:
        return self.faces.padding

    def residual_interior(self, size: int) -> np.ndarray:
        """The residual's unpadded faces box-downsampled (solid-angle weighted) to ``size``."""
        return downsample(self.residual, self.size, self.padding, size)


def downsample(data: np.ndarray, size: int, padding: int, new_size: int) -> np.ndarray:
    """Unpadded faces ``[2, n, n, C]`` at ``new_size`` from padded ``[2, M, M, C]`` at ``size``.

    Each new texel is the solid-angle-weighted mean of the ``b x b`` texels it covers
    (``b = size / new_size``, an integer): exact for energy.
    """
    if size % new_size:
        raise ValueError(f"face size {size} is not a multiple of {new_size}")
    b = size // new_size
    if b == 1:
        inner = data[:, padding : padding + size, padding : padding + size]
        return np.array(inner, dtype=np.float64)
    omega = pb.texel_solid_angles(size, 0)
    out = np.empty((data.shape[0], new_size, new_size, data.shape[-1]))
    native.load("diffuse").downsample(_contiguous(data), omega, int(padding), int(b), out)
    return out


def _contiguous(data: np.ndarray) -> np.ndarray:
    """``data`` C-contiguous, float32 kept, anything else as float64 (the kernels' two types)."""
    dtype = np.float32 if data.dtype == np.float32 else np.float64
    return np.ascontiguousarray(data, dtype=dtype)


@functools.lru_cache(maxsize=16)
def face_grid(size: int, padding: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texel-centre ``s``, ``t`` ``[M, M]`` and directions ``[2, M, M, 3]`` of both faces.

    Cached per (size, padding); the arrays are read-only.
    """
    c = pb.coordinates(size, padding)
    t, s = np.meshgrid(c, c, indexing="ij")
    dirs = np.stack([pb.face_to_dir(f, s, t) for f in (pb.FRONT, pb.BACK)])
    for a in (s, t, dirs):
        a.flags.writeable = False
    return s, t, dirs


def extend(interior: np.ndarray, padding: int) -> np.ndarray:
    """Pad unpadded faces ``[2, n, n, C]`` by ``padding`` texels filled by inversion.

    A texel outside the square lies beyond the rim (r > 1): it is the direction whose coordinates
    on the other face are ``(s, t) / r^2`` (r' < 1), read there bilinearly (conventions.md
    section 3: never clamped).
    """
    n = interior.shape[1]
    m = n + 2 * padding
    out = np.empty((2, m, m, interior.shape[-1]), dtype=np.float64)
    out[:, padding : padding + n, padding : padding + n] = interior
    if padding == 0:
        return out
    outside, dirs = _pad_directions(n, padding)
    for face in (pb.FRONT, pb.BACK):
        out[face][outside] = pb.lookup(interior, 0, dirs[face])
    return out


@functools.lru_cache(maxsize=8)
def _pad_directions(n: int, padding: int) -> tuple[np.ndarray, np.ndarray]:
    """(mask of the pad texels ``[M, M]``, their directions per face ``[2, K, 3]``): the same for
    every probe of a size, so computed once (read-only)."""
    m = n + 2 * padding
    c = pb.coordinates(n, padding)
    t, s = np.meshgrid(c, c, indexing="ij")
    outside = np.ones((m, m), dtype=bool)
    outside[padding : padding + n, padding : padding + n] = False
    dirs = np.stack([pb.face_to_dir(face, s[outside], t[outside]) for face in (pb.FRONT, pb.BACK)])
    for a in (outside, dirs):
        a.flags.writeable = False
    return outside, dirs


@ignore_underflow
def decompose(
    faces: Faces, threshold: float = 8.0, max_lights: int = MAX_LIGHTS, lmax: int = DETAIL_SH_ORDER
) -> Environment:
    """Split ``faces`` into lights, residual and the residual's SH (module docstring)."""
    kernels = native.load("diffuse")
    data = _contiguous(faces.data)
    disc = pb.disc_solid_angles(faces.size, faces.padding)
    luma = np.asarray(LUMA, dtype=np.float64)
    lum = np.empty(data.shape[:3])
    total = np.empty(data.shape[-1])
    kernels.luminance_and_mean(data, disc, luma, lum, total)
    mean = total / (4.0 * math.pi)
    mean_lum = float(mean @ luma)
    inside = np.broadcast_to(disc > 0.0, lum.shape)
    disc_lum = lum[inside]
    cap = threshold * max(mean_lum, 1e-30)
    if disc_lum.size > max_lights:
        cap = max(
            cap, float(np.partition(disc_lum, disc_lum.size - max_lights - 1)[-max_lights - 1])
        )
    residual = np.empty(data.shape)
    kernels.cap_residual(data, lum, cap, residual)
    bright = inside & (lum > cap)
    face, row, col = np.nonzero(bright)
    c = pb.coordinates(faces.size, faces.padding)
    excess = data[bright].astype(np.float64) - residual[bright]
    lights = Lights(
        np.ascontiguousarray(pb.face_to_dir(face, c[col], c[row]).reshape(-1, 3)),
        np.ascontiguousarray(excess * np.broadcast_to(disc, lum.shape)[bright][:, None]),
    )
    # SH of the residual from a 128-texel downsample (the SH of a 128^2 face is exact to l = 8
    # well below the decomposition's needs: any error just moves signal between SH and detail).
    small = min(faces.size, 128)
    while faces.size % small:
        small //= 2
    low = downsample(residual, faces.size, faces.padding, small)
    low_disc = pb.disc_solid_angles(small, 0)
    # Project the residual minus its exact mean and put the mean into c_00 by hand: a constant
    # then has exactly no l > 0 content (the quadrature would alias ~1e-4 of it into them).
    res_mean = np.einsum("fjic,ji->c", residual, disc) / (4.0 * math.pi)
    if small % 2 == 0:
        sh = sh_project_faces(low - res_mean, low_disc, lmax)
    else:
        _, _, low_dirs = face_grid(small, 0)
        omega = np.broadcast_to(low_disc, low.shape[:3])
        sh = sh_project(low_dirs, omega, low - res_mean, lmax)
    sh[0] = res_mean * math.sqrt(4.0 * math.pi)
    return Environment(faces, residual, lights, cap, sh, mean)


def _ggx_light_sums(
    queries: np.ndarray, dirs: np.ndarray, energy: np.ndarray, param: float
) -> np.ndarray:
    """:func:`~satbake.prefilter.lobes.lobe_sums` of the lights for GGX, faster: the light loop
    has no branch (the weight is 0 behind the lobe) and its sums are reassociated (independent
    SIMD partial sums over the lights, no other IEEE shortcut), equal to the sequential sums to
    ~1e-15 relative (every term is >= 0)."""
    out = np.empty((queries.shape[0], 3))
    native.load("diffuse").ggx_light_sums(queries, dirs, energy, float(param), out)
    return out


def lights_term(lights: Lights, dirs: np.ndarray, lobe: Lobe) -> np.ndarray:
    """``sum_l w(R . d_l) E_l / int w dOmega`` ``[..., 3]``: the lights prefiltered exactly."""
    d = np.asarray(dirs, dtype=np.float64)
    if lights.count == 0:
        return np.zeros(d.shape)
    q = np.ascontiguousarray(d.reshape(-1, 3))
    dirs_, energy = np.ascontiguousarray(lights.dirs), np.ascontiguousarray(lights.energy)
    if lobe.kind_code == KIND_GGX:
        sums = _ggx_light_sums(q, dirs_, energy, float(lobe.parameter))
    else:
        sums = lobe_sums(q, dirs_, energy, lobe.kind_code, float(lobe.parameter))
    return np.asarray((sums / lobe.integral).reshape(d.shape))


def _point_ratio(
    queries: np.ndarray,
    dirs: np.ndarray,
    values: np.ndarray,
    omega: np.ndarray,
    kind: int,
    param: float,
) -> np.ndarray:
    """``sum w v Omega / sum w Omega`` per query over points (the normalised brute force)."""
    out = np.zeros((queries.shape[0], 3))
    native.load("diffuse").point_ratio(queries, dirs, values, omega, int(kind), float(param), out)
    return out


@ignore_underflow
def brute_residual(
    env: Environment, dirs: np.ndarray, lobe: Lobe, size: int = BRUTE_SIZE
) -> np.ndarray:
    """The residual prefiltered by brute force over ``size``-texel faces (normalised), ``[..., 3]``.

    Every disc texel of both faces is a point at its centre with its exact disc solid angle; the
    sum is normalised by the same quadrature of the lobe, so a constant comes back exactly.
    """
    size = min(size, env.size)
    while env.size % size:
        size //= 2
    low = env.residual_interior(size)
    _, _, low_dirs = face_grid(size, 0)
    disc = pb.disc_solid_angles(size, 0)
    keep = np.broadcast_to(disc > 0, low.shape[:3])
    d = np.asarray(dirs, dtype=np.float64)
    q = np.ascontiguousarray(d.reshape(-1, 3))
    out = _point_ratio(
        q,
        np.ascontiguousarray(low_dirs[keep]),
        np.ascontiguousarray(low[keep]),
        np.ascontiguousarray(np.broadcast_to(disc, keep.shape)[keep]),
        lobe.kind_code,
        float(lobe.parameter),
    )
    return np.asarray(out.reshape(d.shape))


# --------------------------------------------------------------------------------------------
# Irradiance.


def _paper(env: Environment, dirs: np.ndarray, backend: Backend, encoding: str) -> np.ndarray:
    """Hensley et al.'s diffuse: one order-2 SAT lookup of the radiance faces per normal.

    Faces at :data:`PAPER_SIZE`, width from the clamped cosine's variance in pole s-units,
    ``sigma_tex = 0.337 (1 + r^2) N / 2``, ``w = sqrt(6 sigma_tex^2 + 1)`` (sat-math.md 8.2),
    floor/ceil blended; the normal's texel is the nearest one (the paper's per-pixel lookup).
    """
    size = min(PAPER_SIZE, env.size)
    while env.size % size:
        size //= 2
    full = np.asarray(env.faces.data, dtype=np.float64)
    interior = downsample(full, env.size, env.padding, size)
    sigma_rim = PAPER_SIGMA * 2.0 * size / 2.0
    w_max = math.ceil(math.sqrt(6.0 * sigma_rim**2 + 1.0)) + 1
    padding = padding_for(2, w_max) + 1
    image = extend(interior, padding).astype(np.float32)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    face, s, t = pb.dir_to_face(d)
    n = size
    col = np.clip(np.floor((s + 1.0) * 0.5 * n), 0, n - 1).astype(np.int64) + padding
    row = np.clip(np.floor((t + 1.0) * 0.5 * n), 0, n - 1).astype(np.int64) + padding
    c = pb.coordinates(n, padding)
    r2 = c[col] ** 2 + c[row] ** 2
    sigma = PAPER_SIGMA * (1.0 + r2) * n / 2.0
    width = np.sqrt(6.0 * sigma**2 + 1.0)
    w0 = np.floor(width).astype(np.int64)
    frac = width - w0
    out = np.empty((d.shape[0], 3))
    build = backend.build
    for f in (pb.FRONT, pb.BACK):
        img = np.ascontiguousarray(image[f])
        table = build(img, plan_encoding(img, 2, encoding, w_max))
        sel = face == f
        lo = table.sample(row[sel], col[sel], w0[sel])
        hi = table.sample(row[sel], col[sel], w0[sel] + 1)
        out[sel] = lo * (1.0 - frac[sel, None]) + hi * frac[sel, None]
    return out.reshape(np.shape(dirs))


@ignore_underflow
def irradiance(
    env: Environment,
    dirs: np.ndarray,
    method: str = "brute",
    backend: Backend | None = None,
    encoding: str = "wrap",
) -> np.ndarray:
    """``E(N) / pi`` ``[..., 3]`` at unit normals ``dirs`` by ``method`` (module docstring)."""
    cosine = Lobe("cosine", 1.0)
    if method == "brute":
        return brute_residual(env, dirs, cosine) + lights_term(env.lights, dirs, cosine)
    if method == "sh9+lights":
        bands = cosine.funk_hecke(2)
        return sh_evaluate(env.sh[:9], dirs, bands) + lights_term(env.lights, dirs, cosine)
    if method == "sh9":
        bands = cosine.funk_hecke(2)
        return sh_evaluate(total_sh(env, 2), dirs, bands)
    if method == "paper":
        if backend is None:
            raise ValueError("the paper's diffuse method needs a backend to build its SAT")
        return _paper(env, dirs, backend, encoding)
    raise ValueError(f"diffuse method must be one of {', '.join(DIFFUSE_METHODS)}, not {method!r}")


def total_sh(env: Environment, lmax: int) -> np.ndarray:
    """SH of the whole environment (residual + lights) up to ``lmax`` ``[(lmax + 1)^2, 3]``."""
    lights = env.lights
    out = env.sh[: (lmax + 1) ** 2].copy()
    if lights.count:
        out += sh_basis(lights.dirs, lmax).T @ lights.energy
    return out


def sh_json(env: Environment) -> dict[str, Any]:
    """The ``sh.json`` document: SH9 of the radiance and of ``E / pi``, plus the lights."""
    cosine_bands = Lobe("cosine", 1.0).funk_hecke(2)[band_index(2)][:, None]
    radiance = total_sh(env, 2)
    residual = env.sh[:9]
    return {
        "basis": "real orthonormal SH, l <= 2, index l*l+l+m, no Condon-Shortley phase, on world "
        "(x, y, z) with +Y up: 0.282095, 0.488603 y, 0.488603 z, 0.488603 x, "
        "1.092548 xy, 1.092548 yz, 0.315392 (3z^2-1), 1.092548 xz, 0.546274 (x^2-y^2)",
        "convention": "conventions.md section 1 (right-handed, +Y up)",
        "radiance": [[float(v) for v in row] for row in radiance],
        "irradiance_over_pi": [[float(v) for v in row] for row in radiance * cosine_bands],
        "residual_radiance": [[float(v) for v in row] for row in residual],
        "residual_irradiance_over_pi": [[float(v) for v in row] for row in residual * cosine_bands],
        "lights": env.lights.to_json(),
        "lights_note": "E/pi(N) = SH(residual_irradiance_over_pi)(N) + sum_l max(N.d_l, 0) "
        "energy_l / pi; energy in radiance x steradians",
        "light_cap_luminance": env.cap,
    }
