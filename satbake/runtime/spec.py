"""The reference runtime shader's parameters for a bake: :class:`RuntimeSpec` from its manifest.

``gl/runtime/satbake_ibl.glsl`` (emitted by :mod:`satbake.runtime.shader` with these parameters
as defines) implements the definitions below (``docs/runtime-shader.md``); the float64 evaluator
the render tests compare it with, pixel by pixel, lives on the test side
(``tests/helpers/runtime_eval.py``).

**SAT specular** ``satbake_specular(R, r)`` reads the bake's radiance SATs (``sat_order<n>.exr``):

* roughness grid ``g_0 = 0 < g_1 < ...``: 0, then the fit grid of
  :data:`satbake.prefilter.lobes.FIT_GRID` (0.05, 0.10, ...) up to the largest roughness whose
  kernels fit the tables (:func:`runtime_spec`); ``r`` is clamped to ``[0, g_max]`` and the two
  bracketing grid levels are blended linearly;
* level ``g > 0`` is the bake's own lobe mixture
  ``satbake.prefilter.lobes.mixture(Lobe(lobe, g))``: per component (order n, pole width w, energy
  share a) the width and radial shift at the lookup's face radius come from
  :func:`satbake.prefilter.chain.component_geometry`, the texel width ``T = width N / 2`` is
  blended between ``floor`` and ``ceil`` by :func:`satbake.prefilter.chain.blend_widths` (the same
  functions the bake filters its chains with) and clamped to the table's ``max_width``; the
  component is the order-n SAT filter of integer width ``w`` centred at the continuous texel
  position ``x`` (shifted radially): anchor ``a = x + n (w - 1) / 2`` per axis, linearly
  interpolated between the integer anchors ``floor(a)`` and ``floor(a) + 1``.  At texel centres
  this is exactly :meth:`satbake.sat.tables.SatTable.sample` (an odd ``n (w - 1)`` gives the two
  averaged anchors).  Level ``g = 0`` is the order-n filter of width 1: bilinear interpolation of
  the faces;
* components whose order the bake did not build are replaced by the nearest built order with the
  same variance (``w' = w sqrt(n / n')``);
* faces: front for ``y >= eps``, back for ``y <= -eps``, blended linearly in y in between
  (``eps = 2 / N``, one rim texel): the lookup is continuous across the seam;
* every table read is an integer texel; the decode is ``docs/encodings.md``'s
  ``mu + step w^(-2n) signed(sum c S)``, which the shader evaluates as
  ``2^step_log2 (R + m w^(2n)) / w^(2n)`` with the offset added in exact integer arithmetic.

**Diffuse** ``satbake_diffuse(N)``: bilinear lookup (:func:`satbake.geometry.paraboloid.bilinear`)
of the dual-paraboloid irradiance faces ``irradiance_dp.exr`` (``E / pi``), with the same seam
blend.

**Chain** ``satbake_chain_specular(R, r)``: ``textureLod`` of the cube chain written as KTX2 / DDS
by :func:`satbake.pipeline.engine_stage.write_engine_outputs`, at ``lod`` = piecewise-linear in the
chain's roughness list.

Texture layout (what the shader binds; :func:`sat_layers`, :func:`irradiance_layers`): one 2-D
array texture per SAT order, layer ``3 face + channel`` (face 0 front, channel R, G, B), texel
``(i, j)`` = table entry ``[j, i]``; ``wrap`` tables as ``RG32UI`` (64 bits) or ``RGBA32UI``
(128 bits) holding the limbs ``w0 ..`` little-endian, float tables as ``R32F``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from satbake.geometry import paraboloid as pb
from satbake.prefilter.chain import blend_widths, component_geometry
from satbake.prefilter.lobes import FIT_GRID, Lobe, mixture

__all__ = [
    "RuntimeSpec",
    "SpecComponent",
    "SpecLevel",
    "TableInfo",
    "runtime_spec",
    "texel_width",
    "width_blend",
]

U32 = 2.0**-24  # float32 unit roundoff: the shader's arithmetic
SEAM_TEXELS = 1.0  # half-width of the seam blend band, in rim texels (eps = 2 SEAM_TEXELS / N)
REACH_MARGIN = 1.0  # texels kept free between a kernel's footprint and the table's edge
PREFERRED_ORDERS = (2, 3, 1)  # substitution preference when a component's order was not baked
MAX_EXACT_POWER = 2.0**53  # w^(2n) must stay exact in float64 (the CPU decode) and in 64 bits


@dataclass(frozen=True)
class SpecComponent:
    """One SAT read of a level: ``order``, pole ``width`` and ``sigma`` (s-units), energy share.

    ``width == 0`` is the identity (order-n filter of width 1: bilinear interpolation).
    """

    order: int
    width: float
    sigma: float
    share: float


@dataclass(frozen=True)
class SpecLevel:
    """One roughness of the SAT specular grid and its components."""

    roughness: float
    components: tuple[SpecComponent, ...]


@dataclass(frozen=True)
class TableInfo:
    """What the shader needs about the tables of one order (both faces)."""

    order: int
    encoding: str
    path: str
    bits: int
    limbs: int
    max_width: int
    step_log2: tuple[tuple[int, ...], ...]  # [face][channel]
    offset_q: tuple[tuple[int, ...], ...]  # [face][channel], the integer offsets m
    offset: tuple[tuple[float, ...], ...]  # [face][channel], mu (float tables)
    step: tuple[tuple[float, ...], ...]  # [face][channel]


@dataclass(frozen=True)
class RuntimeSpec:
    """Every parameter of the runtime filters of one bake (the shader's ``#define`` s)."""

    face_size: int
    padding: int
    texels: int
    lobe: str
    encoding: str
    tables: dict[int, TableInfo]
    levels: tuple[SpecLevel, ...]
    substituted: tuple[str, ...]  # notes on order substitutions
    irradiance: dict[str, Any] | None  # path, size, padding of irradiance_dp.exr
    chain: dict[str, Any] | None  # path, format, size, roughness list, mip count of the cube chain

    @property
    def seam_band(self) -> float:
        """``eps``: the faces are blended for ``|y| < eps`` (one rim texel, 2 / N)."""
        return 2.0 * SEAM_TEXELS / self.face_size

    @property
    def max_roughness(self) -> float:
        return self.levels[-1].roughness if self.levels else 0.0

    @property
    def roughness(self) -> tuple[float, ...]:
        return tuple(level.roughness for level in self.levels)


# --------------------------------------------------------------------------------------------
# The spec: grid levels that fit the tables.


def _table_info(entries: list[dict[str, Any]]) -> TableInfo:
    by_face = {e["face"]: e for e in entries}
    faces = [by_face[name] for name in pb.FACE_NAMES]
    first = faces[0]
    wrap = first["encoding"] == "wrap"
    return TableInfo(
        order=int(first["order"]),
        encoding=str(first["encoding"]),
        path=str(first["path"]),
        bits=int(first.get("bits", 32)),
        limbs=int(first.get("limbs", 0)),
        max_width=_exact_width(int(first["order"]), min(int(e["max_width"]) for e in faces)),
        step_log2=tuple(
            tuple(int(v) for v in e["step_log2"]) if wrap else (0, 0, 0) for e in faces
        ),
        offset_q=tuple(tuple(int(v) for v in e["offset_q"]) if wrap else (0, 0, 0) for e in faces),
        offset=tuple(tuple(float(v) for v in e["offset"]) for e in faces),
        step=tuple(tuple(float(v) for v in e["step"]) if wrap else (0.0,) * 3 for e in faces),
    )


def _exact_width(order: int, max_width: int) -> int:
    """The widest kernel whose ``w^(2n)`` is exact in float64 (and so in the shader's 64 bits)."""
    width = max_width
    while width > 2 and width ** (2 * order) >= MAX_EXACT_POWER:
        width -= 1
    return width


def _substitute(order: int, available: tuple[int, ...]) -> int:
    if order in available:
        return order
    for candidate in PREFERRED_ORDERS:
        if candidate in available:
            return candidate
    raise ValueError("no SAT tables")


def texel_width(comp: SpecComponent, r0: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(texel width T, radial shift in texels) of a component at face radius ``r0``.

    :func:`satbake.prefilter.chain.component_geometry` scaled by ``N / 2``: the bake's own mapping.
    """
    r0 = np.asarray(r0, dtype=np.float64)
    if comp.width == 0.0:
        return np.zeros_like(r0), np.zeros_like(r0)
    width, shift = component_geometry(comp.sigma, comp.width, r0)
    return width * size / 2.0, shift * size / 2.0


def width_blend(order: int, texels: np.ndarray, max_width: int) -> tuple[np.ndarray, np.ndarray]:
    """(w0, fraction) of :func:`satbake.prefilter.chain.blend_widths`, clamped so
    ``w0 + 1 <= max_width`` (beyond it the result is ``F(max_width)``: continuous in T)."""
    w0, frac = blend_widths(order, np.asarray(texels, dtype=np.float64))
    over = w0 >= max_width
    return np.where(over, max_width - 1, w0), np.where(over, 1.0, frac)


def _level_fits(
    level: SpecLevel, spec_size: int, padding: int, tables: dict[int, TableInfo]
) -> bool:
    """Every component's ceil width <= max_width and its footprint inside the padded face, for
    every lookup radius up to the seam band's edge ``r = sqrt((1 + eps) / (1 - eps))``."""
    eps = 2.0 * SEAM_TEXELS / spec_size
    r0 = np.linspace(0.0, math.sqrt((1.0 + eps) / (1.0 - eps)), 513)
    for comp in level.components:
        info = tables[comp.order]
        texels, shift = texel_width(comp, r0, spec_size)
        w0, frac = width_blend(comp.order, texels, info.max_width)
        widest = np.where(frac > 0.0, w0 + 1, w0)
        if np.any(widest > info.max_width):
            return False
        if comp.width > 0.0 and np.any(texels >= info.max_width):
            return False  # the clamp is a safety net, never part of a level's definition
        # footprint of anchors floor(x + h/2) + {0, 1}: [x - h/2 - 1, x + h/2 + 1] per axis
        centre = r0 * spec_size / 2.0 + shift  # from the face centre, texels
        reach = centre + comp.order * (widest - 1) / 2.0 + 1.0 + REACH_MARGIN
        if np.any(reach > padding + spec_size / 2.0 - 0.5):
            return False
    return True


def _grid_level(lobe: str, roughness: float, available: tuple[int, ...]) -> tuple[SpecLevel, bool]:
    mix = mixture(Lobe(lobe, roughness))
    shares = mix.energy_shares()
    comps = []
    changed = False
    for comp, share in zip(mix.components, shares, strict=True):
        order = _substitute(comp.order, available)
        changed |= order != comp.order
        width = comp.width * math.sqrt(comp.order / order)
        comps.append(SpecComponent(order, width, comp.sigma(), float(share)))
    return SpecLevel(roughness, tuple(comps)), changed


def runtime_spec(manifest: dict[str, Any]) -> RuntimeSpec:
    """The runtime filters' parameters for a bake's manifest (what :mod:`satbake.runtime.shader`
    emits)."""
    size, padding = int(manifest["face_size"]), int(manifest["padding"])
    lobe = str(manifest.get("settings", {}).get("lobe", "ggx"))
    sat: dict[int, list[dict[str, Any]]] = {}
    for entry in manifest["files"]:
        if entry["role"] == "sat":
            sat.setdefault(int(entry["order"]), []).append(entry)
    tables = {order: _table_info(entries) for order, entries in sorted(sat.items())}
    encodings = {t.encoding for t in tables.values()}
    encoding = encodings.pop() if len(encodings) == 1 else ("none" if not encodings else "mixed")
    levels: list[SpecLevel] = []
    notes: list[str] = []
    if tables and encoding != "mixed":
        available = tuple(tables)
        lowest = min(available)
        levels.append(SpecLevel(0.0, (SpecComponent(lowest, 0.0, 0.0, 1.0),)))
        for g in FIT_GRID:
            level, changed = _grid_level(lobe, g, available)
            if not _level_fits(level, size, padding, tables):
                break
            if changed:
                notes.append(f"r={g}: orders {sorted({c.order for c in level.components})}")
            levels.append(level)
    return RuntimeSpec(
        face_size=size,
        padding=padding,
        texels=int(manifest["texels"]),
        lobe=lobe,
        encoding=encoding,
        tables=tables,
        levels=tuple(levels),
        substituted=tuple(notes),
        irradiance=_irradiance_info(manifest),
        chain=_chain_info(manifest),
    )


def _irradiance_info(manifest: dict[str, Any]) -> dict[str, Any] | None:
    for entry in manifest["files"]:
        if entry["role"] == "irradiance" and entry.get("layout") == "dual-paraboloid":
            return {
                "path": entry["path"],
                "size": int(entry["size"]),
                "padding": int(entry["padding"]),
            }
    return None


def _chain_info(manifest: dict[str, Any]) -> dict[str, Any] | None:
    cubes = [e for e in manifest["files"] if e["role"] == "cubemap" and e.get("content") == "chain"]
    if not cubes:
        return None
    first = sorted(cubes, key=lambda e: e["format"] != "ktx2")[0]
    roughness = [m["roughness"] for m in first["mips"] if m.get("level") is not None]
    return {
        "paths": {e["format"]: e["path"] for e in cubes},
        "size": int(first["shape"][1]),
        "mips": len(first["mips"]),
        "roughness": [float(r) for r in roughness],
        "lobe": first.get("lobe", "ggx"),
    }
