"""Split-sum BRDF integration LUT for GGX (Karis 2013), as glTF-IBL-Sampler and Filament emit.

The specular BRDF is GGX with the height-correlated Smith masking-shadowing term (Heitz 2014),
written as the visibility term glTF and Filament use::

    D(h)     = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2),        alpha = roughness^2
    V(v, l)  = 0.5 / ((n.l) sqrt((n.v)^2 (1 - alpha^2) + alpha^2)
                      + (n.v) sqrt((n.l)^2 (1 - alpha^2) + alpha^2))  (= G2 / (4 (n.v)(n.l)))
    Fc       = (1 - v.h)^5                                           (Schlick weight)

With the view at angle acos(mu) from the normal, the two integrals over the hemisphere of l are::

    A(mu, r) = integral (1 - Fc) D V (n.l) dl        B(mu, r) = integral Fc D V (n.l) dl

so the directional albedo of the specular lobe is ``E = F0 A + F90 B``.

* ``"gltf"`` (single scattering): channels (R, G) = (A, B), as glTF-IBL-Sampler's GGX LUT and
  the glTF Sample Viewer's ``f_specular = prefiltered * (F0 * lut.r + F90 * lut.g)``.
* ``"multiscatter"`` (Filament's DFG, ``CubemapIBL::DFV_Multiscatter``): (R, G) = (B, A + B).
  With F90 = 1 the single-scatter albedo is ``mix(R, G, F0) = (1 - F0) R + F0 G``, and Filament's
  energy compensation for multiple scattering (Kulla and Conty 2017, Fdez-Aguera 2019) scales the
  specular lobe by ``1 + F0 (1 / G - 1)`` (``G`` = the albedo with F = 1).

Texel grid (``width`` columns x ``height`` rows, both default 128): column i holds
``n.v = (i + 1/2) / width``, row j holds perceptual roughness ``r = (j + 1/2) / height``; row 0
(the first row in memory and in the files) is the smoothest.  A GL/Vulkan/D3D/WebGL texture
uploaded as is (no vertical flip) is sampled with ``texture(lut, vec2(NdotV, roughness))``.

The LUT is estimated by importance sampling the GGX distribution of visible normals (Heitz 2018)
with a Hammersley point set: each sample's weight is ``G2 / G1(v)`` (bounded by 1), so the
estimate converges much faster than sampling D (n.h) would.  :func:`quadrature_integrals` is an
independent float64 reference (Gauss-Legendre over the half-vector hemisphere) for tests.
"""

from __future__ import annotations

import numpy as np

from satbake import native
from satbake.settings import BRDF_LUT_VARIANTS


def hammersley(count: int) -> np.ndarray:
    """The 2-D Hammersley point set ``[count, 2]``: (i / count, base-2 radical inverse of i)."""
    i = np.arange(count, dtype=np.uint64)
    bits = np.zeros(count, dtype=np.uint64)
    for k in range(32):
        bits |= ((i >> np.uint64(k)) & np.uint64(1)) << np.uint64(31 - k)
    return np.stack([i / count, bits / 2.0**32], axis=-1)


def _lambda_term(cos_theta: np.ndarray | float, alpha2: float) -> np.ndarray:
    """sqrt(alpha^2 + (1 - alpha^2) cos^2) = cos sqrt(1 + alpha^2 tan^2) (Smith GGX)."""
    return np.sqrt(alpha2 + (1.0 - alpha2) * cos_theta * cos_theta)


def reference_sample_sums(mu: np.ndarray, roughness: float, points: np.ndarray) -> np.ndarray:
    """Sums over ``points`` of the (A, B) estimators at each view cosine ``mu``: ``[n, 2]``, in
    numpy: the definition the compiled estimator of :func:`brdf_lut` is tested against.

    Visible-normal sampling (Heitz 2018, JCGT 7(4)) in the frame n = +z, v = (sqrt(1-mu^2), 0, mu).
    """
    alpha = roughness * roughness
    alpha2 = alpha * alpha
    vx = np.sqrt(1.0 - mu * mu)[:, None]
    vz = mu[:, None]
    # Stretch the view into the hemisphere configuration (alpha = 1); vy = 0.
    norm = np.sqrt(alpha2 * vx * vx + vz * vz)
    hx, hz = alpha * vx / norm, vz / norm  # V_h, with y = 0: T1 = (0, 1, 0), T2 = (-hz, 0, hx)
    u1, u2 = points[:, 0][None, :], points[:, 1][None, :]
    radius = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    t1 = radius * np.cos(phi)
    s = 0.5 * (1.0 + hz)
    t2 = (1.0 - s) * np.sqrt(1.0 - t1 * t1) + s * radius * np.sin(phi)
    t3 = np.sqrt(np.maximum(0.0, 1.0 - t1 * t1 - t2 * t2))
    nx = t3 * hx - t2 * hz  # N_h = t1 T1 + t2 T2 + t3 V_h
    ny = t1
    nz = t3 * hz + t2 * hx
    mx, my, mz = alpha * nx, alpha * ny, np.maximum(nz, 0.0)  # unstretch
    length = np.sqrt(mx * mx + my * my + mz * mz)
    mx, mz = mx / length, mz / length
    v_dot_h = np.clip(vx * mx + vz * mz, 0.0, 1.0)
    n_dot_l = 2.0 * v_dot_h * mz - vz  # l = reflect(-v, h)
    lit = n_dot_l > 0.0
    n_dot_l = np.where(lit, n_dot_l, 0.0)
    # G2 / G1(v) = (1 + Lambda_v) / (1 + Lambda_v + Lambda_l), with 1 + Lambda_x = (1 + s_x) / 2,
    # s_x = a_x / cos_x; multiplied through by n.l so that grazing light never divides by 0.
    s_v = _lambda_term(vz, alpha2) / vz
    weight = np.where(
        lit, (1.0 + s_v) * n_dot_l / (s_v * n_dot_l + _lambda_term(n_dot_l, alpha2)), 0
    )
    fc = (1.0 - v_dot_h) ** 5
    sum_b = np.sum(weight * fc, axis=1)
    return np.stack([np.sum(weight, axis=1) - sum_b, sum_b], axis=-1)


def brdf_lut(
    width: int = 128,
    height: int | None = None,
    samples: int = 4096,
    variant: str = "gltf",
) -> np.ndarray:
    """The LUT ``[height, width, 2]`` float64 (see the module docstring for axes and channels).

    ``samples`` Hammersley points per texel.  Against :func:`quadrature_integrals` the error
    falls as 1 / samples: at most about 1.5 / samples (near grazing view and low roughness,
    where the horizon cuts the lobe), about 0.25 / samples on average; 4096 gives <= 4e-4.
    """
    if variant not in BRDF_LUT_VARIANTS:
        raise ValueError(f"variant {variant!r}: choose one of {', '.join(BRDF_LUT_VARIANTS)}")
    height = width if height is None else height
    ab = np.empty((height, width, 2))
    native.load("brdf_lut").sample_sums(hammersley(samples), ab)  # row j: r = (j + 1/2) / height
    ab /= samples
    if variant == "multiscatter":
        return np.stack([ab[..., 1], ab[..., 0] + ab[..., 1]], axis=-1)
    return ab


def _gauss_legendre(a: np.ndarray, b: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights ``[..., order]`` on [a, b], clustered at both ends by t -> 3t^2 - 2t^3.

    The smoothstep substitution makes integrands with (b - x)^(k/2) end behaviour smooth.
    """
    x, w = np.polynomial.legendre.leggauss(order)
    t = 0.5 * (x + 1.0)
    step = t * t * (3.0 - 2.0 * t)
    jacobian = 6.0 * t * (1.0 - t) * 0.5 * w
    span = (b - a)[..., None]
    return a[..., None] + span * step, span * jacobian


def quadrature_integrals(mu: float, roughness: float, order: int = 48) -> tuple[float, float]:
    """(A, B) at one (n.v, roughness) by float64 Gauss-Legendre quadrature; the test reference.

    Integrates over the half vector h = (sin t cos p, sin t sin p, cos t), where
    dl = 4 (v.h) dh, with l = reflect(-v, h) above the horizon exactly when
    cos p > -mu cos(2t) / (sqrt(1 - mu^2) sin(2t)).  The polar range ends at t2 =
    (pi/2 + acos mu) / 2; it is split at t1 = (pi/2 - acos mu) / 2 (below it every azimuth is
    lit) and at atan(alpha 2^k), so each panel resolves the GGX peak of width ~alpha; each panel
    and the lit azimuth range get ``order`` smoothstep-clustered Gauss-Legendre nodes.
    """
    alpha = roughness * roughness
    alpha2 = alpha * alpha
    sin_v = np.sqrt(1.0 - mu * mu)
    theta_v = np.arccos(mu)
    t1, t2 = 0.5 * (0.5 * np.pi - theta_v), 0.5 * (0.5 * np.pi + theta_v)
    peaks = np.arctan(alpha * 2.0 ** np.arange(-6.0, 40.0))
    edges = np.unique(np.concatenate([[0.0, t1, t2], peaks[peaks < t2]]))
    theta, w_theta = _gauss_legendre(edges[:-1], edges[1:], order)
    theta, w_theta = theta.ravel(), w_theta.ravel()
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    limit = -mu * np.cos(2.0 * theta) / (sin_v * np.sin(2.0 * theta))
    phi_max = np.arccos(np.clip(limit, -1.0, 1.0))
    phi, w_phi = _gauss_legendre(np.zeros_like(phi_max), phi_max, order)
    v_dot_h = sin_v * sin_t[:, None] * np.cos(phi) + mu * cos_t[:, None]
    n_dot_l = np.maximum(2.0 * v_dot_h * cos_t[:, None] - mu, 0.0)
    d = alpha2 / (np.pi * (sin_t * sin_t + alpha2 * cos_t * cos_t) ** 2)  # no cancellation
    vis = 0.5 / (n_dot_l * _lambda_term(mu, alpha2) + mu * _lambda_term(n_dot_l, alpha2))
    integrand = vis * n_dot_l * 4.0 * np.maximum(v_dot_h, 0.0) * (d * sin_t)[:, None]
    fc = (1.0 - np.clip(v_dot_h, 0.0, 1.0)) ** 5
    weights = 2.0 * w_theta[:, None] * w_phi  # azimuth symmetric about p = 0
    total = float(np.sum(weights * integrand))
    b = float(np.sum(weights * integrand * fc))
    return total - b, b
