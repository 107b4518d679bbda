"""The reference runtime shader in float64: what ``satbake_ibl.glsl`` computes, on the CPU.

The render tests (``tests/runtime/test_render.py``) compare every pixel the GL shader renders
with this evaluator at the same float32 inputs, within :attr:`Evaluation.bound` (the float32 error
model below, derived in ``docs/runtime-shader.md``, "Tolerances").  It reads the parameters the
shader is emitted with (:func:`satbake.runtime.spec.runtime_spec`) and the bake's own files;
nothing in the package uses it, so it lives with the tests.

Texture layout (what the shader binds; :func:`sat_layers`, :func:`irradiance_layers`): one 2-D
array texture per SAT order, layer ``3 face + channel`` (face 0 front, channel R, G, B), texel
``(i, j)`` = table entry ``[j, i]``; ``wrap`` tables as ``RG32UI`` (64 bits) or ``RGBA32UI``
(128 bits) holding the limbs ``w0 ..`` little-endian, float tables as ``R32F``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from satbake.formats.exr import read_exr_parts
from satbake.geometry import paraboloid as pb
from satbake.manifest import read_manifest
from satbake.runtime.spec import (
    SEAM_TEXELS,
    U32,
    RuntimeSpec,
    SpecLevel,
    runtime_spec,
    texel_width,
    width_blend,
)
from satbake.sat.tables import EncodingPlan, SatTable, _combine_wrap, _read, lattice_weights

__all__ = ["runtime_spec", "texel_width", "width_blend"]  # re-exported: the tests' one name space

# Float32 error model of the shader (docs/runtime-shader.md, "Tolerances").  ``magnitude`` is the
# value itself for wrap tables (every term positive), the absolute combination for float tables.
DECODE_ULPS = 64.0  # per value: int->float 7u, anchor blend 6u, 2^e / w^2n 6u, width blend 3u,
#                     shares 6u, roughness blend 3u, face blend 3u = 34u, rounded up to 64u
POSITION_ULPS = 16.0  # texel position error <= 16 u M (s = x / (1 + |y|): 6u; x N/2 + P: 2u M)
WIDTH_ULPS = 16.0  # width-blend fraction error <= 16 u (T + 1) (rational geometry, no trig)
LEVEL_ULPS = 8.0  # roughness-blend fraction error <= 8 u (1 + 1 / (g_k+1 - g_k))
FACE_ULPS = 4.0  # seam-blend fraction error <= 4 u / (2 eps) + 2 u


def load_tables(folder: str | Path, manifest: dict[str, Any]) -> dict[tuple[int, int], SatTable]:
    """The bake's SATs as :class:`SatTable` ``{(order, face): table}``, read from its EXRs."""
    folder = Path(folder)
    out: dict[tuple[int, int], SatTable] = {}
    cache: dict[str, dict[str, tuple[np.ndarray, dict[str, Any]]]] = {}
    for entry in manifest["files"]:
        if entry["role"] != "sat":
            continue
        path = entry["path"]
        if path not in cache:
            cache[path] = read_exr_parts(folder / path)
        data = np.ascontiguousarray(cache[path][entry["part"]][0])
        wrap = entry["encoding"] == "wrap"
        plan = EncodingPlan(
            encoding="wrap" if wrap else "paper",
            order=int(entry["order"]),
            offset=np.asarray(entry["offset"], dtype=np.float64),
            step=np.asarray(entry["step"], dtype=np.float64) if wrap else None,
            offset_q=np.asarray(entry["offset_q"], dtype=np.int64) if wrap else None,
            bits=int(entry.get("bits", 0)),
            max_width=int(entry["max_width"]),
        )
        if not wrap:
            data = data.astype(np.float32)
        out[int(entry["order"]), pb.FACE_NAMES.index(entry["face"])] = SatTable(data, plan)
    return out


def sat_layers(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """The 2-D array texture of one order: layer ``3 face + channel``.

    ``wrap``: uint32 ``[6, M, M, limbs]`` (``RG32UI`` / ``RGBA32UI``, limb w0 in R); float:
    float32 ``[6, M, M]`` (``R32F``).  Row 0 first: upload as is, read with ``texelFetch``.
    """
    layers = [np.asarray(face)[:, :, c] for face in (front, back) for c in range(3)]
    stacked = np.stack(layers)
    if stacked.dtype == np.uint32:
        return np.ascontiguousarray(stacked)
    return np.ascontiguousarray(stacked, dtype=np.float32)


def irradiance_layers(faces: np.ndarray) -> np.ndarray:
    """``irradiance_dp.exr`` as the 2-D array texture ``[2, M, M, 4]`` float32 (``RGBA32F``,
    alpha 1; layer = face)."""
    data = np.ones((*np.shape(faces)[:3], 4), dtype=np.float32)
    data[..., :3] = faces
    return data


# --------------------------------------------------------------------------------------------
# CPU evaluation (float64) with the float32 error bound of the shader.


@dataclass
class Evaluation:
    """Values ``[K, 3]`` (float64) and the per-texel bound ``[K, 3]`` on a float32 evaluation of
    the same definition (docs/runtime-shader.md, "Tolerances")."""

    value: np.ndarray
    bound: np.ndarray


def _front_weight(y: np.ndarray, eps: float) -> np.ndarray:
    return np.clip((y + eps) / (2.0 * eps), 0.0, 1.0)


def _normalise(dirs: np.ndarray) -> np.ndarray:
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class SatRuntime:
    """The SAT specular filter of :func:`runtime_spec` over a bake's tables, in float64."""

    def __init__(self, spec: RuntimeSpec, tables: dict[tuple[int, int], SatTable]) -> None:
        self.spec = spec
        self.tables = tables

    @classmethod
    def from_bake(cls, folder: str | Path) -> SatRuntime:
        manifest = read_manifest(folder)
        return cls(runtime_spec(manifest), load_tables(folder, manifest))

    # anchor reads -------------------------------------------------------------------------

    def _anchor(
        self, table: SatTable, rows: np.ndarray, cols: np.ndarray, width: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(decoded uncentred filter, magnitude) ``[K, 3]`` at anchors with per-texel widths."""
        n = table.order
        c = lattice_weights(n)
        w = width.astype(np.int64)
        reads = [
            (int(c[k] * c[l]), _read(table.data, rows - l * w, cols - k * w))
            for l in range(n + 1)
            for k in range(n + 1)
        ]
        power = w.astype(np.float64) ** (2 * n)
        if table.encoding == "wrap":
            assert table.plan.step is not None
            comb = _combine_wrap(reads, table.plan.limbs)
            value = comb * table.plan.step / power[:, None] + table.plan.offset
            return value, np.abs(value)
        acc = np.zeros((rows.size, 3))
        mag = np.zeros((rows.size, 3))
        for coef, val in reads:
            acc += coef * val.astype(np.float64)
            mag += abs(coef) * np.abs(val.astype(np.float64))
        return acc / power[:, None] + table.plan.offset, mag / power[:, None] + np.abs(
            table.plan.offset
        )

    def _filter(
        self, table: SatTable, x: np.ndarray, y: np.ndarray, width: np.ndarray, delta_x: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Order-n filter of integer ``width`` at continuous texel positions (x = column):
        (value, magnitude, position-error bound), each ``[K, 3]``."""
        h = table.order * (width - 1) / 2.0
        ax, ay = x + h, y + h
        x0, y0 = np.floor(ax), np.floor(ay)
        gx, gy = (ax - x0)[:, None], (ay - y0)[:, None]
        x0i, y0i = x0.astype(np.int64), y0.astype(np.int64)
        d = {}
        for dy in (0, 1):
            for dx in (0, 1):
                d[dy, dx] = self._anchor(table, y0i + dy, x0i + dx, width)
        wy = {0: 1.0 - gy, 1: gy}
        wx = {0: 1.0 - gx, 1: gx}
        value = sum(wy[dy] * wx[dx] * d[dy, dx][0] for dy in (0, 1) for dx in (0, 1))
        mag = sum(wy[dy] * wx[dx] * d[dy, dx][1] for dy in (0, 1) for dx in (0, 1))
        slope_x = sum(wy[dy] * np.abs(d[dy, 1][0] - d[dy, 0][0]) for dy in (0, 1))
        slope_y = sum(wx[dx] * np.abs(d[1, dx][0] - d[0, dx][0]) for dx in (0, 1))
        return np.asarray(value), np.asarray(mag), np.asarray(delta_x * (slope_x + slope_y))

    def _level(
        self, level: SpecLevel, face: int, s: np.ndarray, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(value, magnitude, geometry bound) ``[K, 3]`` of one grid level on one face."""
        spec = self.spec
        n, p = spec.face_size, spec.padding
        r0 = np.hypot(s, t)
        safe = np.maximum(r0, 1e-300)
        ux, uy = np.where(r0 > 0.0, s / safe, 0.0), np.where(r0 > 0.0, t / safe, 0.0)
        x = (s + 1.0) * (n / 2.0) + (p - 0.5)
        y = (t + 1.0) * (n / 2.0) + (p - 0.5)
        delta_x = POSITION_ULPS * U32 * spec.texels
        value = np.zeros((s.size, 3))
        mag = np.zeros_like(value)
        geo = np.zeros_like(value)
        for comp in level.components:
            table = self.tables[comp.order, face]
            info = spec.tables[comp.order]
            texels, shift = texel_width(comp, r0, n)
            w0, frac = width_blend(comp.order, texels, info.max_width)
            xc, yc = x + shift * ux, y + shift * uy
            v0, m0, g0 = self._filter(table, xc, yc, w0, delta_x)
            f = frac[:, None]
            v, m, g = (1.0 - f) * v0, (1.0 - f) * m0, (1.0 - f) * g0
            upper = frac > 0.0
            if np.any(upper):
                v1, m1, g1 = self._filter(table, xc[upper], yc[upper], w0[upper] + 1, delta_x)
                fu = f[upper]
                v[upper] += fu * v1
                m[upper] += fu * m1
                g[upper] += fu * g1
                delta_f = WIDTH_ULPS * U32 * (texels[upper] + 1.0)
                g[upper] += delta_f[:, None] * np.abs(v1 - v0[upper])
            value += comp.share * v
            mag += comp.share * m
            geo += comp.share * g
        return value, mag, geo

    def specular(self, dirs: np.ndarray, roughness: np.ndarray | float) -> Evaluation:
        """``satbake_specular(R, r)`` at directions ``[..., 3]`` (any length) and roughness."""
        spec = self.spec
        if not spec.levels:
            raise ValueError("this bake has no SAT tables for the runtime filter")
        d = _normalise(dirs)
        count = d.shape[0]
        r = np.clip(np.broadcast_to(np.asarray(roughness, dtype=np.float64), (count,)), 0.0, None)
        grid = np.asarray(spec.roughness)
        r = np.minimum(r, grid[-1])
        if grid.size > 1:
            k = np.clip(np.searchsorted(grid, r, side="right") - 1, 0, grid.size - 2)
            span = grid[k + 1] - grid[k]
            t = np.clip((r - grid[k]) / span, 0.0, 1.0)
            delta_t = LEVEL_ULPS * U32 * (1.0 + 1.0 / span)
        else:
            k, t = np.zeros(count, dtype=np.int64), np.zeros(count)
            delta_t = np.zeros(count)
        eps = spec.seam_band
        wf = _front_weight(d[:, 1], eps)
        value = np.zeros((count, 3))
        bound = np.zeros((count, 3))
        per_face = []
        for face, weight in ((pb.FRONT, wf), (pb.BACK, 1.0 - wf)):
            lo = np.zeros((count, 3))
            hi = np.zeros((count, 3))
            mag = np.zeros((count, 3))
            geo = np.zeros((count, 3))
            for index, level in enumerate(spec.levels):
                w_lo = np.where(k == index, 1.0 - t, 0.0)
                w_hi = np.where(k + 1 == index, t, 0.0)
                sel = (weight > 0.0) & ((w_lo > 0.0) | (w_hi > 0.0))
                if not np.any(sel):
                    continue
                s, tt = pb.dir_to_st(face, d[sel])
                v, m, g = self._level(level, face, s, tt)
                lo[sel] += np.where((k[sel] == index)[:, None], v, 0.0)
                hi[sel] += np.where((k[sel] + 1 == index)[:, None], v, 0.0)
                wl = (w_lo[sel] + w_hi[sel])[:, None]
                mag[sel] += wl * m
                geo[sel] += wl * g
            face_value = (1.0 - t)[:, None] * lo + t[:, None] * hi
            value += weight[:, None] * face_value
            level_term = (delta_t * (t > 0.0))[:, None] * np.abs(hi - lo)
            bound += weight[:, None] * (DECODE_ULPS * U32 * mag + geo + level_term)
            per_face.append(face_value)
        both = (wf > 0.0) & (wf < 1.0)
        delta_w = FACE_ULPS * U32 / (2.0 * eps) + 2.0 * U32
        bound += np.where(both[:, None], delta_w * np.abs(per_face[0] - per_face[1]), 0.0)
        bound += 0.5 * self._max_step()
        return Evaluation(value, bound)

    def _max_step(self) -> np.ndarray:
        """Per channel, the largest wrap quantisation step (0 for float tables)."""
        steps = [np.asarray(t.plan.step) for t in self.tables.values() if t.plan.step is not None]
        return np.max(steps, axis=0) if steps else np.zeros(3)

    def at_texels(
        self, order: int, face: int, rows: np.ndarray, cols: np.ndarray, width: int
    ) -> np.ndarray:
        """The anchor-interpolated filter at integer texel centres: equals ``SatTable.sample``."""
        table = self.tables[order, face]
        w = np.full(np.size(rows), width, dtype=np.int64)
        value, _, _ = self._filter(
            table,
            np.asarray(cols, np.float64).ravel(),
            np.asarray(rows, np.float64).ravel(),
            w,
            0.0,
        )
        return value


def diffuse(faces: np.ndarray, size: int, padding: int, dirs: np.ndarray) -> Evaluation:
    """``satbake_diffuse(N)``: bilinear reads of the irradiance faces ``[2, M, M, 3]`` (E / pi)
    by :func:`satbake.geometry.paraboloid.bilinear` on each face, blended across the seam
    (eps = 2 / N)."""
    d = _normalise(dirs)
    eps = 2.0 * SEAM_TEXELS / size
    wf = _front_weight(d[:, 1], eps)
    m = size + 2 * padding
    value = np.zeros((d.shape[0], 3))
    bound = np.zeros_like(value)
    values = []
    delta_x = POSITION_ULPS * U32 * m
    for face, weight in ((pb.FRONT, wf), (pb.BACK, 1.0 - wf)):
        s, t = pb.dir_to_st(face, d)
        img = np.asarray(faces[face], dtype=np.float64)
        v = pb.bilinear(img, s, t, padding)
        # slopes of the bilinear interpolant: |neighbour differences| bound the position error
        x0, y0, _, _ = pb.bilinear_footprint(m, padding, s, t)
        a, b = img[y0, x0], img[y0, x0 + 1]
        c, e = img[y0 + 1, x0], img[y0 + 1, x0 + 1]
        slope = np.abs(b - a) + np.abs(e - c) + np.abs(c - a) + np.abs(e - b)
        value += weight[:, None] * v
        bound += weight[:, None] * (8.0 * U32 * np.abs(v) + delta_x * slope)
        values.append(v)
    both = (wf > 0.0) & (wf < 1.0)
    delta_w = FACE_ULPS * U32 / (2.0 * eps) + 2.0 * U32
    bound += np.where(both[:, None], delta_w * np.abs(values[0] - values[1]), 0.0)
    return Evaluation(value, bound)


def chain_lod(roughness: np.ndarray | float, levels: list[float] | tuple[float, ...]) -> np.ndarray:
    """The cube chain's mip level for roughness: piecewise linear through ``(r_k, k)``, clamped."""
    grid = np.asarray(levels, dtype=np.float64)
    return np.asarray(np.interp(roughness, grid, np.arange(grid.size, dtype=np.float64)))
