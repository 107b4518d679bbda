"""Offset summed-area tables of orders 1-3: definition, encodings, filters, error bounds.

Definitions (``docs/conventions.md`` section 4, ``docs/encodings.md``):

* An image ``F`` is an ``[M, M, C]`` array indexed ``[j, i]`` (row ``j``, column ``i``).
* ``S_1[j, i] = sum_{j' <= j, i' <= i} G[j', i']`` (inclusive) with ``G = F - mu`` for a per-channel
  offset ``mu``; ``S_n`` applies the same 2-D prefix sum to ``S_{n-1}``.  Reads at negative indices
  are 0 (the image is zero-extended), which the padding of the faces keeps the filters from needing.
* The order-``n`` filter of integer width ``w`` is the n-fold convolution of a ``w``-tap box per
  axis (box, tent, quadratic B-spline), read as ``(n+1)^2`` taps of ``S_n`` spaced ``w`` apart with
  weights ``(-1)^(k+l) C(n,k) C(n,l)``, divided by ``w^(2n)``, plus ``mu``.
* The 1-D footprint of an anchor ``a`` is the ``n(w-1)+1`` taps ``[a - n(w-1), a]``.  A filter
  *centred* at texel ``i`` uses the anchor ``a = i + n(w-1)/2`` when ``n(w-1)`` is even; when it is
  odd the two anchors ``i + (n(w-1) -+ 1)/2`` are averaged, i.e. the kernel is additionally
  convolved with ``[1/2, 1/2]`` so that it stays centred (``kernel_1d`` gives the exact taps).

Encodings (what a table stores):

``float64``  float64 table of ``F - mu`` (mu = face mean per channel).  The CPU reference.
``paper``    float32 table of ``F - mu``, mu the face mean rounded to float32: the paper's method
             (Hensley et al. 2005, offset SATs), kept as the baseline.
``wrap``     integer table with wrap-around arithmetic (sat-math.md section 3):
             ``q = rint(F / step) - m`` (``step`` a power of two, ``m = rint(mu / step)``) summed
             modulo ``2^bits``; 64 bits for orders 1-2, 128 bits for order 3.  Exact and
             bit-identical on every backend; the only error is quantisation,
             ``|F_hat - F| <= step / 2``.  Stored as little-endian uint32 limbs
             ``[M, M, C, bits / 32]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from satbake import native
from satbake.settings import ENCODINGS, ORDERS

if TYPE_CHECKING:
    from collections.abc import Sequence

DEFAULT_ENCODING = "wrap"

U32 = 2.0**-24  # unit roundoff of float32
U64 = 2.0**-53  # unit roundoff of float64


def gamma(k: int, u: float) -> float:
    """Higham's gamma_k = k u / (1 - k u): bound on the relative error of a k-term float sum."""
    if k * u >= 1.0:
        return math.inf
    return k * u / (1.0 - k * u)


def lattice_weights(order: int) -> np.ndarray:
    """1-D read weights ``(-1)^k C(n, k)`` for k = 0..n (read at ``anchor - k * w``)."""
    return np.array([(-1) ** k * math.comb(order, k) for k in range(order + 1)], dtype=np.int64)


def kernel_1d(order: int, width: int) -> np.ndarray:
    """Normalised float64 taps of the *centred* 1-D kernel, left to right (sums to 1).

    ``n(w-1)+1`` taps for even ``n(w-1)``; one more, averaged with ``[1/2, 1/2]``, for odd.
    """
    taps = np.ones(1)
    for _ in range(order):
        taps = np.convolve(taps, np.ones(width))
    if (order * (width - 1)) % 2:
        taps = np.convolve(taps, [0.5, 0.5])
    return taps / taps.sum()


def _anchors(order: int, width: int) -> tuple[int, ...]:
    """Anchor offsets from the centre texel: one, or two to be averaged (odd n(w-1))."""
    h = order * (width - 1)
    return (h // 2,) if h % 2 == 0 else ((h - 1) // 2, (h + 1) // 2)


# --------------------------------------------------------------------------------------------
# Encoding plans: the per-channel parameters every backend uses, decided once on the host.


@dataclass(frozen=True)
class EncodingPlan:
    """Everything a backend needs to build a table bit-for-bit like the CPU reference.

    ``offset`` is mu per channel (float64, exactly representable in the table's input type:
    float32 for ``paper``, ``m * step`` for ``wrap``).  For ``wrap``: ``step`` per channel (a power
    of two), ``offset_q`` = m per channel (int64), ``bits`` 64 or 128.
    """

    encoding: str
    order: int
    offset: np.ndarray
    step: np.ndarray | None = None
    offset_q: np.ndarray | None = None
    bits: int = 0
    max_width: int = 0

    @property
    def limbs(self) -> int:
        """uint32 words per channel of a ``wrap`` table (0 for float encodings)."""
        return self.bits // 32

    def manifest(self) -> dict[str, object]:
        """The JSON description of the encoding a shader or reader needs to decode the table."""
        info: dict[str, object] = {
            "encoding": self.encoding,
            "order": self.order,
            "offset": [float(x) for x in self.offset],
            "max_width": self.max_width,
        }
        if self.encoding == "wrap":
            assert self.step is not None and self.offset_q is not None
            info.update(
                bits=self.bits,
                limbs=self.limbs,
                limb_order="little-endian uint32",
                step=[float(x) for x in self.step],
                step_log2=[int(math.log2(x)) for x in self.step],
                offset_q=[int(x) for x in self.offset_q],
            )
        return info


def _peak_kernel_weight(order: int, width: int) -> float:
    """Largest integer tap of the un-normalised 1-D kernel box_w^{*n}."""
    taps = np.ones(1)
    for _ in range(order):
        taps = np.convolve(taps, np.ones(width))
    return float(taps.max())


def plan_encoding(
    image: np.ndarray,
    order: int,
    encoding: str = DEFAULT_ENCODING,
    max_width: int | None = None,
    precision: float | None = None,
) -> EncodingPlan:
    """Choose offsets (and for ``wrap`` the quantisation step) for a table of ``image``.

    ``max_width`` is the widest kernel the table will be read with; ``wrap`` sizes its step so that
    no filter of width <= max_width overflows (sat-math.md section 3.3).  Default: the widest
    kernel that fits the image, ``M // order``.  ``precision``: the fraction of each channel's
    scale a ``wrap`` step's half may reach before 128-bit words are used (default
    :data:`PRECISION_RELATIVE`; see :func:`_needs_128_bits`).
    """
    if encoding not in ENCODINGS:
        raise ValueError(f"unknown SAT encoding {encoding!r}; expected one of {ENCODINGS}")
    if order not in ORDERS:
        raise ValueError(f"SAT order must be 1, 2 or 3, not {order!r}")
    m = image.shape[0]
    width_cap = max(1, m // order)
    w_max = width_cap if max_width is None else int(max_width)
    if not 1 <= w_max <= width_cap:
        raise ValueError(f"max_width {w_max} must be in [1, {width_cap}] for a {m}-texel table")
    data = np.asarray(image).reshape(-1, image.shape[-1])
    if data.dtype not in (np.float32, np.float64):
        data = data.astype(np.float64)
    mean = data.mean(axis=0, dtype=np.float64)
    if encoding == "float64":
        return EncodingPlan(encoding, order, mean, max_width=w_max)
    if encoding == "paper":
        return EncodingPlan(
            encoding, order, mean.astype(np.float32).astype(np.float64), max_width=w_max
        )
    extents = _extents(data, mean)
    plan = _plan_wrap(data, mean, order, w_max, 64, extents)
    relative = PRECISION_RELATIVE if precision is None else float(precision)
    if _needs_128_bits(image, data, plan, relative, extents):
        return _plan_wrap(data, mean, order, w_max, 128, extents)
    return plan


def _extents(data: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """``[4, C]`` per channel of ``data [K, C]`` (float32 or float64, read as float64): the
    lowest value, ``max |x|``, ``max |x - mean|`` and ``sum |x - mean|``, in one compiled pass
    (numpy needed eight, most of a table's planning time).  Empty data: zeros."""
    if not data.shape[0]:
        return np.zeros((4, data.shape[1]))
    out = np.empty((4, data.shape[1]))
    native.load("sat_plan").extents(
        np.ascontiguousarray(data), np.ascontiguousarray(mean, dtype=np.float64), out
    )
    return out


def _quantised_extent(data: np.ndarray, c: int, step: float, m_q: float) -> tuple[float, float]:
    """``max`` and ``sum`` of ``|rint(x / step) - m_q|`` over channel ``c`` of ``data`` (one
    compiled pass)."""
    data = np.ascontiguousarray(data)
    return native.load("sat_plan").quantised_extent(data, int(c), float(step), float(m_q))


PRECISION_WIDTH = 5
"""Narrowest kernel width the relative-precision rule of ``wrap`` plans for (docs/encodings.md)."""
PRECISION_RELATIVE = 1e-6
"""A table uses 128-bit words when a 64-bit step's half exceeds this fraction of a channel's
scale: the darkest ``PRECISION_WIDTH`` box mean of a non-negative channel (a 10x margin under the
1e-5 relative target at widths >= 5), the peak magnitude of a signed one."""


def _needs_128_bits(
    image: np.ndarray,
    data: np.ndarray,
    plan: EncodingPlan,
    relative: float = PRECISION_RELATIVE,
    extents: np.ndarray | None = None,
) -> bool:
    """The precision rule (docs/encodings.md): 64-bit words unless their step loses
    ``PRECISION_RELATIVE`` of some channel's scale.  A non-negative channel's scale is its darkest
    ``PRECISION_WIDTH`` box mean (relative error of every filter result of width >= 5; the darkest
    texel bounds it below, so the box is only computed when the texel test fails); a signed
    channel's (e.g. a residual's) is its peak ``max |x|`` (it has no relative error to keep).
    All-zero channels need nothing.  ``extents``: :func:`_extents` of ``data``, if known."""
    assert plan.step is not None
    if not data.size:
        return False
    if extents is None:
        extents = _extents(data, data.mean(axis=0, dtype=np.float64))
    half = plan.step / 2.0
    lowest, peak = extents[0], extents[1]
    signed = lowest < 0.0
    if np.any(signed & (half > relative * peak)):
        return True
    candidates = ~signed & (peak > 0.0) & (half > relative * lowest)
    if not np.any(candidates):
        return False
    darkest = _darkest_box(np.asarray(image, dtype=np.float64)[..., candidates], PRECISION_WIDTH)
    return bool(np.any((darkest > 0.0) & (plan.step[candidates] / 2.0 > relative * darkest)))


def _darkest_box(image: np.ndarray, width: int) -> np.ndarray:
    """Per channel, the smallest mean of any ``width x width`` texel block of ``[M, M, C]``.

    Every order-n kernel of width ``width`` is an average of such box means, so (up to the
    wider boxes, which average over more texels) this bounds the darkest filter result below.
    """
    if image.ndim != 3 or min(image.shape[:2]) < width:
        return np.zeros(image.shape[-1])
    s = np.zeros((image.shape[0] + 1, image.shape[1] + 1, image.shape[2]))
    s[1:, 1:] = np.cumsum(np.cumsum(image, axis=0), axis=1)
    w = width
    box = s[w:, w:] - s[:-w, w:] - s[w:, :-w] + s[:-w, :-w]
    return np.asarray(box.min(axis=(0, 1))) / (w * w)


def _plan_wrap(
    data: np.ndarray,
    mean: np.ndarray,
    order: int,
    w_max: int,
    bits: int,
    extents: np.ndarray | None = None,
) -> EncodingPlan:
    """Power-of-two steps per channel: the finest for which every filter result fits in bits - 1.

    ``data [K, C]``; ``extents``: :func:`_extents` of it, if known."""
    kmax = _peak_kernel_weight(order, w_max)
    if extents is None:
        extents = _extents(data, mean)
    data = np.ascontiguousarray(data)
    steps, offsets_q = [], []
    for c in range(data.shape[1]):
        peak, spread, total = (float(x) for x in extents[1:, c])
        # A-priori bound on |sum K (x) K g| (sat-math.md 3.3), in image units.
        bound = min(spread * float(w_max) ** (2 * order), total * kmax * kmax)
        bound = max(bound, 2.0**-100)
        e = math.ceil(math.log2(bound)) - (bits - 3)  # one sign bit, two margin bits
        # rint(F / step) and m must fit an int64 so every backend forms q exactly.
        e = max(e, math.ceil(math.log2(max(peak, 2.0**-100))) - 61)
        e = max(e, -100)  # keep F / step inside float32 range on the GPU
        while True:
            step = 2.0**e
            m_q = int(np.rint(mean[c] / step))
            q_max, q_sum = (
                _quantised_extent(data, c, step, float(m_q)) if data.shape[0] else (0.0, 0.0)
            )
            r_bound = min(q_max * float(w_max) ** (2 * order), q_sum * kmax * kmax)
            if r_bound < 2.0 ** (bits - 2) and q_max < 2.0**62:
                break
            e += 1
        steps.append(step)
        offsets_q.append(m_q)
    step_arr = np.array(steps)
    offset_q = np.array(offsets_q, dtype=np.int64)
    return EncodingPlan(
        "wrap", order, offset_q * step_arr, step_arr, offset_q, bits=bits, max_width=w_max
    )


def quantise(image: np.ndarray, plan: EncodingPlan) -> np.ndarray:
    """int64 ``q = rint(F / step) - m`` per channel: the exact integer input of a ``wrap`` table."""
    assert plan.step is not None and plan.offset_q is not None
    return np.rint(np.asarray(image, dtype=np.float64) / plan.step).astype(np.int64) - plan.offset_q


# --------------------------------------------------------------------------------------------
# The CPU reference build (numpy).  Backends must reproduce these arrays.


def _prefix_2d(a: np.ndarray, times: int) -> np.ndarray:
    for _ in range(times):
        a = np.cumsum(np.cumsum(a, axis=0, dtype=a.dtype), axis=1, dtype=a.dtype)
    return a


def _limbs_normalise(limbs: np.ndarray) -> np.ndarray:
    """Propagate carries of 32-bit limbs held in uint64 (last axis), modulo 2^(32 * limbs)."""
    mask = np.uint64(0xFFFFFFFF)
    out = limbs.copy()
    for k in range(out.shape[-1] - 1):
        carry = out[..., k] >> np.uint64(32)
        out[..., k] &= mask
        out[..., k + 1] += carry
    out[..., -1] &= mask
    return out


def _int_to_limbs(q: np.ndarray, limbs: int) -> np.ndarray:
    """Two's-complement uint32 limbs (in uint64 carriers) of int64 values, sign-extended."""
    u = q.astype(np.int64).view(np.uint64)
    out = np.zeros((*q.shape, limbs), dtype=np.uint64)
    out[..., 0] = u & np.uint64(0xFFFFFFFF)
    out[..., 1] = u >> np.uint64(32)
    if limbs > 2:
        out[..., 2:] = np.where(q < 0, np.uint64(0xFFFFFFFF), np.uint64(0))[..., None]
    return out


def _prefix_2d_limbs(limbs: np.ndarray, times: int) -> np.ndarray:
    """Inclusive 2-D prefix sums of 128-bit values held as 4 x 32-bit limbs (exact, wrapping)."""
    for _ in range(times):
        for axis in (0, 1):
            limbs = _limbs_normalise(np.cumsum(limbs, axis=axis, dtype=np.uint64))
    return limbs


def reference_table(image: np.ndarray, plan: EncodingPlan) -> np.ndarray:
    """Build the raw table of ``image`` per ``plan`` with numpy; the oracle for every backend.

    Returns float64 / float32 ``[M, M, C]`` for float encodings, uint32 ``[M, M, C, limbs]`` for
    ``wrap``.
    """
    order = plan.order
    if plan.encoding == "float64":
        return _prefix_2d(np.asarray(image, dtype=np.float64) - plan.offset, order)
    if plan.encoding == "paper":
        g = np.asarray(image, dtype=np.float32) - plan.offset.astype(np.float32)
        return _prefix_2d(g.astype(np.float32), order)
    q = quantise(image, plan)
    if plan.bits == 64:
        table = _prefix_2d(q.view(np.uint64), order)
        return table.view(np.uint32).reshape((*q.shape, 2))
    table = _prefix_2d_limbs(_int_to_limbs(q, plan.limbs), order)
    return table.astype(np.uint32)


# --------------------------------------------------------------------------------------------
# Reading tables.


def _read(table: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Gather ``table[rows, cols]``: zero for negative indices (the image is zero-extended).

    Indices past the far edge are clamped; only kernels that :meth:`SatTable.fits` read there.
    """
    inside = (rows >= 0) & (cols >= 0)
    last = table.shape[0] - 1
    vals = table[np.clip(rows, 0, last), np.clip(cols, 0, last)]
    zero = np.zeros((), dtype=table.dtype)
    return np.where(inside.reshape(inside.shape + (1,) * (vals.ndim - inside.ndim)), vals, zero)


def _combine_wrap(reads: Sequence[tuple[int, np.ndarray]], limbs: int) -> np.ndarray:
    """Signed integer combination ``sum c * T`` in Z / 2^bits, returned as float64 (exact to 2^-53).

    ``reads`` holds (coefficient, uint32 limbs [..., limbs]) pairs.
    """
    if limbs == 2:
        acc = np.zeros(reads[0][1].shape[:-1], dtype=np.uint64)
        for coef, limb in reads:
            word = np.ascontiguousarray(limb).view(np.uint64)[..., 0]
            acc += np.uint64(coef % 2**64) * word
        return acc.view(np.int64).astype(np.float64)
    pos = np.zeros(reads[0][1].shape, dtype=np.uint64)
    neg = np.zeros_like(pos)
    for coef, limb in reads:  # |coef| <= 9 and 16 reads: each limb sum stays far below 2^64
        (pos if coef > 0 else neg)[...] += np.uint64(abs(coef)) * limb.astype(np.uint64)
    pos, neg = _limbs_normalise(pos), _limbs_normalise(neg)
    diff = np.zeros_like(pos)
    borrow = np.zeros(pos.shape[:-1], dtype=np.uint64)
    for k in range(limbs):  # limb-wise subtraction with borrow, modulo 2^128
        d = pos[..., k].astype(np.int64) - neg[..., k].astype(np.int64) - borrow.astype(np.int64)
        borrow = (d < 0).astype(np.uint64)
        diff[..., k] = (d + (borrow.astype(np.int64) << 32)).astype(np.uint64)
    negative = diff[..., -1] >= np.uint64(0x80000000)
    magnitude = np.where(negative[..., None], _limbs_negate(diff), diff)
    value = np.zeros(magnitude.shape[:-1])
    for k in reversed(range(limbs)):  # Horner over non-negative limbs: relative error ~2^-53
        value = value * 2.0**32 + magnitude[..., k].astype(np.float64)
    return np.where(negative, -value, value)


def _limbs_negate(limbs: np.ndarray) -> np.ndarray:
    """Two's-complement negation of normalised 32-bit limbs (in uint64 carriers)."""
    inverted = limbs ^ np.uint64(0xFFFFFFFF)
    inverted[..., 0] += np.uint64(1)
    return _limbs_normalise(inverted)


@dataclass
class SatTable:
    """One summed-area table of one image (a face), as built by a backend.

    ``data`` is the raw table (see :func:`reference_table` for dtypes and shapes); ``plan`` holds
    the offsets and quantisation.  :meth:`filter` and :meth:`sample` evaluate filters in float64.
    """

    data: np.ndarray
    plan: EncodingPlan
    backend: str = "cpu"
    device: str = ""
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def order(self) -> int:
        return self.plan.order

    @property
    def encoding(self) -> str:
        return self.plan.encoding

    @property
    def size(self) -> int:
        return int(self.data.shape[0])

    @property
    def channels(self) -> int:
        return int(self.data.shape[2])

    def _check_width(self, width: int) -> None:
        if width < 1:
            raise ValueError(f"filter width must be >= 1, not {width}")
        if self.encoding == "wrap" and width > self.plan.max_width:
            raise ValueError(
                f"width {width} exceeds this wrap table's max_width {self.plan.max_width}; "
                "wider kernels could overflow its integer range"
            )

    def _combination(self, rows: np.ndarray, cols: np.ndarray, width: int) -> np.ndarray:
        """Unnormalised ``sum c_k c_l S_n[row - l w, col - k w]`` at anchors, in float64."""
        c = lattice_weights(self.order)
        reads = [
            (int(c[k] * c[l]), _read(self.data, rows - l * width, cols - k * width))
            for l in range(self.order + 1)
            for k in range(self.order + 1)
        ]
        if self.encoding == "wrap":
            return _combine_wrap(reads, self.plan.limbs)
        acc = np.zeros(reads[0][1].shape, dtype=np.float64)
        for coef, val in reads:
            acc += coef * val.astype(np.float64)
        return acc

    def _decode(self, combination: np.ndarray, width: int) -> np.ndarray:
        scale = float(width) ** (-2 * self.order)
        if self.encoding == "wrap":
            assert self.plan.step is not None
            return combination * (self.plan.step * scale) + self.plan.offset
        return combination * scale + self.plan.offset

    def sample(self, rows: np.ndarray, cols: np.ndarray, width: int | np.ndarray) -> np.ndarray:
        """Centred filter values at integer texels ``(rows, cols)`` (any broadcastable shapes).

        ``width`` is an integer width, or an array of them (one per texel).  Texels whose kernel
        leaves the table read the zero-extended image; use :meth:`fits` to mask them.  float64
        ``[..., C]``.
        """
        rows, cols = np.broadcast_arrays(np.asarray(rows), np.asarray(cols))
        widths = np.broadcast_to(np.asarray(width, dtype=np.int64), rows.shape)
        out = np.empty((*rows.shape, self.channels), dtype=np.float64)
        for w in np.unique(widths):
            sel = widths == w
            w_int = int(w)
            self._check_width(w_int)
            r, cc = rows[sel], cols[sel]
            anchors = _anchors(self.order, w_int)
            acc = np.zeros((*r.shape, self.channels), dtype=np.float64)
            for dy in anchors:
                for dx in anchors:
                    acc += self._combination(r + dy, cc + dx, w_int)
            out[sel] = self._decode(acc / len(anchors) ** 2, w_int)
        return out

    def fits(self, rows: np.ndarray, cols: np.ndarray, width: int | np.ndarray) -> np.ndarray:
        """True where the centred kernel lies entirely inside the table."""
        half = -(-self.order * (np.asarray(width) - 1) // 2)
        m = self.size
        return (rows - half >= 0) & (cols - half >= 0) & (rows + half < m) & (cols + half < m)

    def filter(self, width: int) -> np.ndarray:
        """The order-n filter of integer ``width`` centred at every texel: float64 ``[M, M, C]``.

        NaN where the kernel does not fit inside the table.
        """
        self._check_width(width)
        j, i = np.mgrid[0 : self.size, 0 : self.size]
        out = self.sample(j, i, width)
        out[~self.fits(j, i, width)] = np.nan
        return out

    def error_bound(self, width: int, image: np.ndarray | None = None) -> np.ndarray:
        """Per-texel bound on ``|filter(width) - direct_filter(image, order, width)|``.

        ``wrap``: ``step / 2`` (quantisation of each input texel, averaged by a positive kernel)
        plus the float64 decode.  Float encodings: every sum is bounded, for any summation order, by
        ``gamma_k sum |terms|`` (Higham 2002, 4.2), so each stored entry is off by at most
        ``gamma_(2 n M + 1) A`` with ``A = (C_x C_y)^n |F - mu|``; the signed read combination adds
        these with weights |c| (sum 4^n) and the float64 evaluation adds ``gamma_((n+1)^2)`` of the
        absolute combination.  ``image`` (the face the table was built from) is required for float
        encodings.
        """
        if self.encoding == "wrap":
            assert self.plan.step is not None
            value = np.abs(self.filter(width))
            return self.plan.step / 2 + 8 * U64 * (value + np.abs(self.plan.offset))
        if image is None:
            raise ValueError("error_bound of a float table needs the image it was built from")
        u = U64 if self.encoding == "float64" else U32
        n, m = self.order, self.size
        magnitude = _prefix_2d(np.abs(np.asarray(image, dtype=np.float64) - self.plan.offset), n)
        stored = SatTable(magnitude, EncodingPlan("float64", n, np.zeros(self.channels)))
        absolute = _abs_combination(stored, width)
        table_abs = _abs_combination(
            SatTable(np.abs(self.data.astype(np.float64)), stored.plan), width
        )
        scale = float(width) ** (-2 * n)
        bound = gamma(2 * n * m + 1, u) * absolute + gamma((n + 1) ** 2 + 2, U64) * table_abs
        return bound * scale + 4 * U64 * np.abs(self.plan.offset)


def _abs_combination(table: SatTable, width: int) -> np.ndarray:
    """``sum |c_k c_l| T[reads]`` at every texel (anchors averaged as in the filter), float64."""
    n = table.order
    c = np.abs(lattice_weights(n))
    j, i = np.mgrid[0 : table.size, 0 : table.size]
    anchors = _anchors(n, width)
    acc = np.zeros((table.size, table.size, table.channels))
    for dy in anchors:
        for dx in anchors:
            for l in range(n + 1):
                for k in range(n + 1):
                    acc += c[k] * c[l] * _read(table.data, j + dy - l * width, i + dx - k * width)
    acc /= len(anchors) ** 2
    acc[~table.fits(j, i, width)] = np.nan
    return acc


# --------------------------------------------------------------------------------------------
# The float64 direct convolution: the reference every filter is tested against.


def direct_filter(image: np.ndarray, order: int, width: int) -> np.ndarray:
    """Float64 separable direct convolution with the centred kernel of :func:`kernel_1d`.

    Same output convention as :meth:`SatTable.filter` (NaN where the kernel does not fit).  All
    terms are positive for a non-negative image, so its own relative error is below
    ``taps * 2^-53`` (about 1e-13), far under every bound tested against it.
    """
    taps = kernel_1d(order, width)
    half = (len(taps) - 1) // 2
    img = np.asarray(image, dtype=np.float64)
    m = img.shape[0]
    out = np.full(img.shape, np.nan)
    if 2 * half >= m:
        return out
    rows = np.empty((m, m - 2 * half, img.shape[2]))
    for c in range(img.shape[2]):
        for j in range(m):
            rows[j, :, c] = np.convolve(img[j, :, c], taps[::-1], mode="valid")
    inner = np.empty((m - 2 * half, m - 2 * half, img.shape[2]))
    for c in range(img.shape[2]):
        for i in range(m - 2 * half):
            inner[:, i, c] = np.convolve(rows[:, i, c], taps[::-1], mode="valid")
    out[half : m - half, half : m - half] = inner
    return out
