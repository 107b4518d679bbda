"""Helpers shared by ``bench/stability.py`` and ``bench/time_vs_error.py``.

Machine description (CPU, cores, load average, GL renderer, CL device), seeded test faces (real
probe backgrounds resampled into one dual-paraboloid face, synthetic worst cases, a hard-edged
sun), and the float64 direct convolution evaluated only on whole rows and columns of a face, so
that 4096-texel faces with N/4-wide kernels stay cheap.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SHARED_PROBES = ROOT.parent / "shared" / "probes"
RESULTS = ROOT / "bench" / "results"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from satbake.geometry import paraboloid as pb  # noqa: E402
from satbake.sat.tables import kernel_1d  # noqa: E402

LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec.709


def log(message: str) -> None:
    """Progress line on stderr (stdout carries the final table)."""
    print(f"[bench] {message}", file=sys.stderr, flush=True)


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def machine_info(gl: Any = None, cl: Any = None) -> dict[str, Any]:
    """CPU model, cores, platform and library versions; GL renderer and CL device if open."""
    from satbake.sat.backends.cpu import cpu_model

    info: dict[str, Any] = {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "load_average": load_average(),
    }
    try:
        from satbake.native import build_info

        info["kernels"] = f"compiled for {build_info.ISA or 'default'} by {build_info.COMPILER}"
    except ImportError:
        info["kernels"] = None
    info["gl_renderer"] = gl.device() if gl is not None else None
    info["cl_device"] = cl.device() if cl is not None else None
    return info


def machine_line(info: dict[str, Any]) -> str:
    """One markdown sentence describing the machine."""
    return (
        f"{info['cpu_model']}, {info['cores']} cores, {info['platform']}, Python "
        f"{info['python']}, numpy {info['numpy']}, kernels {info.get('kernels')}; GL: "
        f"{info.get('gl_renderer') or 'not opened'}; CL: {info.get('cl_device') or 'not opened'}"
    )


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Top-level keys indented, each element of a list of rows on one line, floats to 6 digits."""
    path.parent.mkdir(parents=True, exist_ok=True)
    parts = []
    for key, value in _rounded(data).items():
        if isinstance(value, list) and value and isinstance(value[0], dict):
            rows = ",\n  ".join(json.dumps(v, default=_json_default) for v in value)
            parts.append(f"{json.dumps(key)}: [\n  {rows}\n ]")
        else:
            text = json.dumps(value, indent=1, default=_json_default).replace("\n", "\n ")
            parts.append(f"{json.dumps(key)}: {text}")
    path.write_text("{\n " + ",\n ".join(parts) + "\n}\n")


def _rounded(obj: Any) -> Any:
    if isinstance(obj, float | np.floating):
        x = float(obj)
        return x if not math.isfinite(x) or x == 0 else float(f"{x:.6g}")
    if isinstance(obj, dict):
        return {k: _rounded(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_rounded(v) for v in obj]
    return obj


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj)}")


@contextmanager
def timed(store: dict[str, float], key: str) -> Iterator[None]:
    start = time.perf_counter()
    try:
        yield
    finally:
        store[key] = store.get(key, 0.0) + time.perf_counter() - start


def pyplot() -> Any:
    """matplotlib.pyplot with the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fmt(x: float | None) -> str:
    """Compact scientific notation for tables (``-`` for missing)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if x == 0:
        return "0"
    if math.isinf(x):
        return "inf"
    return f"{x:.1e}"


# --------------------------------------------------------------------------------------------
# Test faces: one dual-paraboloid face (front), luminance, float32 [M, M, 1], median 1.


@cache
def _probe(name: str) -> Any:
    import logging

    from satbake.source.probe import load_probe

    logging.getLogger("satbake").setLevel(logging.ERROR)  # "no colour space" notices
    return load_probe(SHARED_PROBES / f"{name}.exr")


def probe_names() -> list[str]:
    """The shared probes beside the checkout (``../shared/probes``), without extension."""
    return sorted(p.stem for p in SHARED_PROBES.glob("*.exr"))


def probe_face(name: str, size: int, padding: int) -> np.ndarray:
    """Front face of a shared probe, luminance, ``[M, M]`` float64 (2x2 sub-samples below 1024).

    Bilinear lookups of the source at texel centres (the padding holds the inverted directions
    of the other hemisphere, as in the pipeline).
    """
    probe = _probe(name)
    c = pb.coordinates(size, padding)
    sub = 2 if size < 1024 else 1
    offsets = ((np.arange(sub) + 0.5) / sub - 0.5) * (2.0 / size)
    out = np.zeros((c.size, c.size))
    for dy in offsets:
        for dx in offsets:
            for start in range(0, c.size, 256):
                t = (c[start : start + 256] + dy)[:, None]
                s = (c + dx)[None, :]
                rgb = probe.lookup(pb.face_to_dir(pb.FRONT, s, t))
                out[start : start + 256] += rgb @ LUMA
    return out / sub**2


def sky_face(size: int, padding: int, seed: int) -> np.ndarray:
    """sat-math.md 2.4's correlated log-normal sky (no sun), ``[M, M]`` float64.

    log-radiance: a Gaussian random field with spectrum ``(1 + (k/3)^2)^-1.4`` (k in cycles per
    face width), unit sigma, plus 0.35 sigma white detail and a vertical gradient.
    """
    rng = np.random.default_rng(seed)
    m = size + 2 * padding
    g = min(m, 1024)  # the field is smooth: synthesise at <= 1024 and interpolate
    k = np.fft.fftfreq(g, d=1.0 / (g * size / m))
    kk = np.hypot(k[:, None], k[None, :])
    amp = (1.0 + (kk / 3.0) ** 2) ** -0.7
    field = np.fft.ifft2(amp * np.fft.fft2(rng.standard_normal((g, g)))).real
    field /= field.std()
    if g != m:
        x = np.linspace(0, g - 1, m)
        field = np.array([np.interp(x, np.arange(g), row) for row in field])
        field = np.array([np.interp(x, np.arange(g), col) for col in field.T]).T
    ramp = np.linspace(-0.5, 0.5, m)[:, None]
    return np.exp(field + 0.35 * rng.standard_normal((m, m)) + ramp)


def corner_face(size: int, padding: int, seed: int) -> np.ndarray:
    """Synthetic worst case for float tables: white log-normal texture (sigma 0.5) darkening
    100x from the top-left to the bottom-right corner, where the table entries are largest."""
    rng = np.random.default_rng(seed)
    m = size + 2 * padding
    ramp = np.add.outer(np.arange(m), np.arange(m)) / (2.0 * (m - 1))
    return np.exp(0.5 * rng.standard_normal((m, m))) * 10.0 ** (-2.0 * ramp)


def sun_radius_texels(size: int, degrees: float) -> float:
    """Radius in face texels of a disc of ``degrees`` angular radius at the face centre (4/N rad
    per texel there)."""
    return math.radians(degrees) * size / 4.0


def add_sun(face: np.ndarray, centre: tuple[int, int], radius: float, peak: float) -> np.ndarray:
    """Add a hard-edged disc of radiance ``peak`` (texels whose centre lies within ``radius``,
    at least the centre texel)."""
    out = face.copy()
    r = max(radius, 0.5)
    cy, cx = centre
    reach = math.ceil(r)
    y0, y1 = max(cy - reach, 0), min(cy + reach + 1, face.shape[0])
    x0, x1 = max(cx - reach, 0), min(cx + reach + 1, face.shape[1])
    yy, xx = np.mgrid[y0:y1, x0:x1]
    disc = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    out[y0:y1, x0:x1] += np.where(disc, peak, 0.0)
    return out


def normalise(face: np.ndarray, size: int, padding: int, floor: float = 1e-3) -> np.ndarray:
    """Scale to median 1 over the face interior and floor at ``floor`` (no zero radiance, so the
    relative error is defined everywhere; a few clamped negatives of one probe are zero)."""
    inner = face[padding : padding + size, padding : padding + size]
    return np.maximum(face / float(np.median(inner)), floor)


def crop(face: np.ndarray, padding: int, new_padding: int) -> np.ndarray:
    """The same face with ``new_padding <= padding`` texels of padding per side."""
    cut = padding - new_padding
    return face[cut : face.shape[0] - cut, cut : face.shape[1] - cut] if cut else face


# --------------------------------------------------------------------------------------------
# The float64 direct convolution on whole rows and columns.


def direct_lines(
    image: np.ndarray, order: int, width: int, padding: int, rows: np.ndarray, cols: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Float64 direct convolution of ``image`` ``[M, M]`` with the centred order-``order`` kernel
    of :func:`satbake.sat.tables.kernel_1d`, on face rows ``rows`` (all N face columns) and face
    columns ``cols`` (all N face rows); face index ``k`` is table index ``k + padding``.

    Returns ``([len(rows), N], [N, len(cols)])``.  All terms are positive, so the relative error
    is below ``2 L 2^-53`` (L taps), about 1e-12 at the widest kernel here.
    """
    taps = kernel_1d(order, width)
    half = (taps.size - 1) // 2
    m = image.shape[0]
    size = m - 2 * padding
    lo, hi = padding - half, padding + size + half
    if lo < 0:
        raise ValueError(f"padding {padding} too small for order {order} width {width}")
    img = np.asarray(image, dtype=np.float64)

    def band(index: np.ndarray) -> np.ndarray:
        weights = np.zeros((index.size, m))
        for r, k in enumerate(index):
            weights[r, k + padding - half : k + padding + half + 1] = taps
        return weights

    along_rows = band(rows) @ img  # vertical pass for the chosen rows: [k, M]
    row_out = np.stack([np.correlate(v[lo:hi], taps, "valid") for v in along_rows])
    along_cols = img @ band(cols).T  # horizontal pass for the chosen columns: [M, k]
    col_out = np.stack([np.correlate(v[lo:hi], taps, "valid") for v in along_cols.T], axis=1)
    return row_out, col_out


def lines_to_texels(
    rows: np.ndarray, cols: np.ndarray, size: int, padding: int
) -> tuple[np.ndarray, np.ndarray]:
    """Table (row, col) indices of the texels :func:`direct_lines` returns, in its order."""
    face = np.arange(size) + padding
    r1, c1 = np.broadcast_arrays(rows[:, None] + padding, face[None, :])
    r2, c2 = np.broadcast_arrays(face[:, None], cols[None, :] + padding)
    return np.concatenate([r1.ravel(), r2.ravel()]), np.concatenate([c1.ravel(), c2.ravel()])


def relative_stats(got: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """max, p99 and median of ``|got - ref| / ref`` (ref > 0), and the max absolute error."""
    with np.errstate(all="ignore"):
        err = np.abs(got - ref)
        rel = err / ref
    rel = np.where(np.isfinite(rel), rel, np.inf)
    return {
        "max": float(np.max(rel)),
        "p99": float(np.percentile(rel, 99)),
        "median": float(np.median(rel)),
        "max_abs": float(np.max(np.where(np.isfinite(err), err, np.inf))),
    }


def run_guarded(fn: Callable[..., Any], what: str, failures: dict[str, str], *args: Any) -> Any:
    """``fn(*args)``; on an exception record it under ``what`` and return None."""
    try:
        return fn(*args)
    except Exception as exc:  # a bench reports what it could not measure and goes on
        failures[what] = f"{type(exc).__name__}: {exc}"
        log(f"{what}: {failures[what]}")
        return None


# --------------------------------------------------------------------------------------------
# Reading cube maps by direction, as an engine's seamless bilinear cube sampler does.


def cube_sampler(faces: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Seamless bilinear lookup ``dirs [K, 3] -> [K, C]`` of GL cube faces ``[6, S, S, C]``.

    Each face is padded by one texel taken from its neighbours (bilinear at the padding texel's
    direction on the face that direction belongs to), so lookups blend across edges like
    ``GL_TEXTURE_CUBE_MAP_SEAMLESS``; at the 8 corners the padding is that lookup's value.
    """
    from satbake.geometry import projections as proj

    table = np.asarray(faces, dtype=np.float64)
    size = table.shape[1]

    def clamped(dirs: np.ndarray) -> np.ndarray:
        face, x, y = proj.dir_to_cube(dirs, size)
        return _bilinear(table, face, x - 0.5, y - 0.5, 0, size)

    padded = np.empty((6, size + 2, size + 2, table.shape[-1]))
    padded[:, 1:-1, 1:-1] = table
    idx = np.arange(-1, size + 1) + 0.5
    ring = np.ones((size + 2, size + 2), dtype=bool)
    ring[1:-1, 1:-1] = False
    yy, xx = np.meshgrid(idx, idx, indexing="ij")
    for f in range(6):
        dirs = proj.cube_to_dir(f, xx[ring], yy[ring], size)
        padded[f][ring] = clamped(dirs)

    def lookup(dirs: np.ndarray) -> np.ndarray:
        face, x, y = proj.dir_to_cube(dirs, size)
        return _bilinear(padded, face, x + 0.5, y + 0.5, 0, size + 2)

    return lookup


def _bilinear(
    table: np.ndarray, face: np.ndarray, x: np.ndarray, y: np.ndarray, lo: int, n: int
) -> np.ndarray:
    """Bilinear read of ``table[face]`` at continuous texel indices (x, y), clamped to [lo, n-1]."""
    x = np.clip(x, lo, n - 1.0)
    y = np.clip(y, lo, n - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.intp), max(n - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.intp), max(n - 2, 0))
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x1, y1 = np.minimum(x0 + 1, n - 1), np.minimum(y0 + 1, n - 1)
    top = table[face, y0, x0] * (1.0 - fx) + table[face, y0, x1] * fx
    bottom = table[face, y1, x0] * (1.0 - fx) + table[face, y1, x1] * fx
    return np.asarray(top * (1.0 - fy) + bottom * fy)


def sphere_directions(count: int, seed: int) -> np.ndarray:
    """``count`` seeded directions uniform on the sphere, float64 ``[count, 3]``."""
    d = np.random.default_rng(seed).standard_normal((count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)
