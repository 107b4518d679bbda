"""Compiled (numba) CPU table builds: one fused streaming pass for any order (sat-math.md 6.3).

The reference (:func:`satbake.sat.reference_table`) computes, ``order`` times, a cumulative sum
down the columns and then along the rows of the whole array.  Here each image row is read once
and carried through all orders while it is in cache (sat-math.md 6.3):

    S_k[y] = S_k[y - 1] + rowscan(S_{k-1}[y]),   S_0 = the offset or quantised image,

with one row buffer ``prev[k] = S_k[y - 1]`` per intermediate order and the previous output row
for the last, so each texel costs one store per order.  Integer (``wrap``) tables are exact
modulo 2^64 / 2^128 and so bit-identical to the reference; float32 (``paper``) tables associate
the sums differently from numpy (within ``gamma_k * sum|terms|`` all the same).  Traffic is one
read of the image and one write of the table (1R1W) whatever the order; row buffers stay in L2.

Quantisation is :func:`satbake.sat.quantise` done per texel: ``rint(float64(F) / step) - m``.
Only 1-4 channels are compiled (:func:`supports`); the CPU backend uses the reference otherwise.
Kernels are compiled once per process (``cache=True`` keeps them on disk beside this module).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # the backend falls back to the numpy reference
    numba = None  # type: ignore[assignment]

from satbake.sat import EncodingPlan

ENCODINGS = ("paper", "wrap")
AVAILABLE = numba is not None


def _jit(fn):
    return numba.njit(cache=True, nogil=True, boundscheck=False)(fn) if numba else fn


def _inline(fn):
    return numba.njit(inline="always")(fn) if numba else fn


# One texel through all orders.  ``prev[k, x, c]`` is S_(k+1)[y-1, x, c] for the intermediate
# orders (updated in place); ``out[ym, x, c]`` is S_order[y-1, x, c] (for y = 0, ``ym`` is the
# last row, which build_into zeroes first and which is written last); ``run`` holds the row sums
# of the three orders at this channel, a tuple so that it lives in registers across the x loop.
# Returns (S_order[y, x, c], new run).


@_inline
def _cascade(v, run, prev, out, ym, x, c, order):
    above = out[ym, x, c]
    r0, r1, r2 = run
    r0 += v
    if order == 1:
        return above + r0, (r0, r1, r2)
    s = prev[0, x, c] + r0
    prev[0, x, c] = s
    r1 += s
    if order == 2:
        return above + r1, (r0, r1, r2)
    s = prev[1, x, c] + r1
    prev[1, x, c] = s
    r2 += s
    return above + r2, (r0, r1, r2)


@_inline
def _add128(a_lo, a_hi, b_lo, b_hi):
    lo = a_lo + b_lo
    return lo, a_hi + b_hi + (np.uint64(1) if lo < a_lo else np.uint64(0))


@_inline
def _cascade128(v_lo, v_hi, run, prev, out, ym, x, c, order):
    """As _cascade on (low, high) uint64 pairs: ``prev[k, x, c, 0 / 1]``, ``out[..., 0 / 1]``."""
    a_lo, a_hi = out[ym, x, c, 0], out[ym, x, c, 1]
    l0, h0, l1, h1, l2, h2 = run
    l0, h0 = _add128(l0, h0, v_lo, v_hi)
    if order == 1:
        lo, hi = _add128(a_lo, a_hi, l0, h0)
        return lo, hi, (l0, h0, l1, h1, l2, h2)
    s_lo, s_hi = _add128(prev[0, x, c, 0], prev[0, x, c, 1], l0, h0)
    prev[0, x, c, 0], prev[0, x, c, 1] = s_lo, s_hi
    l1, h1 = _add128(l1, h1, s_lo, s_hi)
    if order == 2:
        lo, hi = _add128(a_lo, a_hi, l1, h1)
        return lo, hi, (l0, h0, l1, h1, l2, h2)
    s_lo, s_hi = _add128(prev[1, x, c, 0], prev[1, x, c, 1], l1, h1)
    prev[1, x, c, 0], prev[1, x, c, 1] = s_lo, s_hi
    l2, h2 = _add128(l2, h2, s_lo, s_hi)
    lo, hi = _add128(a_lo, a_hi, l2, h2)
    return lo, hi, (l0, h0, l1, h1, l2, h2)


@_inline
def _quantise(f, inv_step, offset_q):
    """satbake.sat.quantise of one texel, rint(float64(F) / step) - m, as int64.

    step is a power of two, so F / step == F * (1 / step) exactly (no float64 over/underflow
    for float32 F and the plan's step range): the same value without a division.
    """
    return np.int64(np.rint(np.float64(f) * inv_step)) - offset_q


# Up to four channels, each with its own register-resident run tuple, so the channels' row-sum
# chains are independent (ILP); per-channel parameters are padded to 4.  ``ym`` is the previous
# row, or the pre-zeroed last row for y = 0.


@_jit
def _build_f32(image, offset, order, out):
    """paper: ``out[M, M, C]`` float32 = S_order of ``image - offset`` (float32 arithmetic)."""
    m, n, ch = image.shape
    prev = np.zeros((2, n, ch), dtype=np.float32)
    z = np.float32(0.0)
    for y in range(m):
        ym = y - 1 if y > 0 else m - 1
        t0 = t1 = t2 = t3 = (z, z, z)
        for x in range(n):
            v, t0 = _cascade(image[y, x, 0] - offset[0], t0, prev, out, ym, x, 0, order)
            out[y, x, 0] = v
            if ch > 1:
                v, t1 = _cascade(image[y, x, 1] - offset[1], t1, prev, out, ym, x, 1, order)
                out[y, x, 1] = v
            if ch > 2:
                v, t2 = _cascade(image[y, x, 2] - offset[2], t2, prev, out, ym, x, 2, order)
                out[y, x, 2] = v
            if ch > 3:
                v, t3 = _cascade(image[y, x, 3] - offset[3], t3, prev, out, ym, x, 3, order)
                out[y, x, 3] = v


@_jit
def _build_u64(image, inv_step, offset_q, order, out):
    """wrap, 64 bits: ``out[M, M, C]`` uint64 = S_order of ``quantise(image)`` modulo 2^64."""
    m, n, ch = image.shape
    prev = np.zeros((2, n, ch), dtype=np.uint64)
    z = np.uint64(0)
    for y in range(m):
        ym = y - 1 if y > 0 else m - 1
        t0 = t1 = t2 = t3 = (z, z, z)
        for x in range(n):
            q = np.uint64(_quantise(image[y, x, 0], inv_step[0], offset_q[0]))
            v, t0 = _cascade(q, t0, prev, out, ym, x, 0, order)
            out[y, x, 0] = v
            if ch > 1:
                q = np.uint64(_quantise(image[y, x, 1], inv_step[1], offset_q[1]))
                v, t1 = _cascade(q, t1, prev, out, ym, x, 1, order)
                out[y, x, 1] = v
            if ch > 2:
                q = np.uint64(_quantise(image[y, x, 2], inv_step[2], offset_q[2]))
                v, t2 = _cascade(q, t2, prev, out, ym, x, 2, order)
                out[y, x, 2] = v
            if ch > 3:
                q = np.uint64(_quantise(image[y, x, 3], inv_step[3], offset_q[3]))
                v, t3 = _cascade(q, t3, prev, out, ym, x, 3, order)
                out[y, x, 3] = v


@_inline
def _widen(q):
    """int64 -> (low, high) words of its 128-bit two's complement."""
    return np.uint64(q), (~np.uint64(0) if q < 0 else np.uint64(0))


@_jit
def _build_u128(image, inv_step, offset_q, order, out):
    """wrap, 128 bits: ``out[M, M, C, 2]`` uint64 (low, high) modulo 2^128, add with carry."""
    m, n, ch = image.shape
    prev = np.zeros((2, n, ch, 2), dtype=np.uint64)
    z = np.uint64(0)
    for y in range(m):
        ym = y - 1 if y > 0 else m - 1
        t0 = t1 = t2 = t3 = (z, z, z, z, z, z)
        for x in range(n):
            lo, hi = _widen(_quantise(image[y, x, 0], inv_step[0], offset_q[0]))
            lo, hi, t0 = _cascade128(lo, hi, t0, prev, out, ym, x, 0, order)
            out[y, x, 0, 0], out[y, x, 0, 1] = lo, hi
            if ch > 1:
                lo, hi = _widen(_quantise(image[y, x, 1], inv_step[1], offset_q[1]))
                lo, hi, t1 = _cascade128(lo, hi, t1, prev, out, ym, x, 1, order)
                out[y, x, 1, 0], out[y, x, 1, 1] = lo, hi
            if ch > 2:
                lo, hi = _widen(_quantise(image[y, x, 2], inv_step[2], offset_q[2]))
                lo, hi, t2 = _cascade128(lo, hi, t2, prev, out, ym, x, 2, order)
                out[y, x, 2, 0], out[y, x, 2, 1] = lo, hi
            if ch > 3:
                lo, hi = _widen(_quantise(image[y, x, 3], inv_step[3], offset_q[3]))
                lo, hi, t3 = _cascade128(lo, hi, t3, prev, out, ym, x, 3, order)
                out[y, x, 3, 0], out[y, x, 3, 1] = lo, hi


def supports(image: np.ndarray, plan: EncodingPlan) -> bool:
    """True if the fast path can build this table (numba present, 1-4 channels, paper / wrap)."""
    return (
        AVAILABLE
        and image.ndim == 3
        and 1 <= image.shape[2] <= 4
        and (plan.encoding == "paper" or (plan.encoding == "wrap" and plan.bits in (64, 128)))
    )


def empty_table(image: np.ndarray, plan: EncodingPlan) -> np.ndarray:
    """Uninitialised storage for :func:`build_into` (float32, uint64 or uint64 pairs)."""
    if plan.encoding == "paper":
        return np.empty(image.shape, dtype=np.float32)
    if plan.encoding == "wrap" and plan.bits in (64, 128):
        return np.empty(image.shape + ((2,) if plan.bits == 128 else ()), dtype=np.uint64)
    raise ValueError(f"the fast CPU path builds {ENCODINGS}, not {plan.encoding!r}")


def build_into(image: np.ndarray, plan: EncodingPlan, out: np.ndarray) -> None:
    """Build the table of a C-contiguous float32 ``[M, M, C]`` image into ``empty_table()``."""
    if numba is None:
        raise ImportError("numba is not installed")
    if not supports(image, plan):
        raise ValueError(f"the fast CPU path cannot build {plan.encoding} of shape {image.shape}")
    out[-1] = 0  # read as row -1 (S[-1] = 0) by the first row, overwritten by the last
    ch = image.shape[2]
    if plan.encoding == "paper":
        offset = np.zeros(4, dtype=np.float32)
        offset[:ch] = plan.offset.astype(np.float32)
        _build_f32(image, offset, plan.order, out)
        return
    assert plan.step is not None and plan.offset_q is not None
    inv_step = np.ones(4, dtype=np.float64)
    inv_step[:ch] = 1.0 / plan.step
    if not np.all(np.frexp(inv_step)[0] == 0.5):
        raise ValueError("wrap steps must be powers of two")
    offset_q = np.zeros(4, dtype=np.int64)
    offset_q[:ch] = plan.offset_q
    kernel = _build_u64 if plan.bits == 64 else _build_u128
    kernel(image, inv_step, offset_q, plan.order, out)


def as_reference_layout(table: np.ndarray, plan: EncodingPlan) -> np.ndarray:
    """View storage as :func:`~satbake.sat.reference_table` returns it (uint32 limbs for wrap)."""
    if plan.encoding == "paper":
        return table
    return table.view(np.uint32).reshape((*table.shape[:3], plan.limbs))


def build_table(image: np.ndarray, plan: EncodingPlan) -> np.ndarray:
    """The raw table of ``image`` exactly as :func:`satbake.sat.reference_table` defines it."""
    img = np.ascontiguousarray(image, dtype=np.float32)
    out = empty_table(img, plan)
    build_into(img, plan, out)
    return as_reference_layout(out, plan)
