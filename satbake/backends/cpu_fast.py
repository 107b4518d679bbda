"""Compiled (numba) CPU table builds: column cascades, serial row scans, parallel row bands.

The reference (:func:`satbake.sat.reference_table`) computes, ``order`` times, a cumulative sum
down the columns and then along the rows of the whole array, ``S_n = (C_x C_y)^n g``.  The
operators commute, so here ``S_n = C_x^n A_n`` with ``A_n = C_y^n g``, streamed row by row
(sat-math.md 6.3):

    A_1[y] = A_1[y - 1] + g[y],   A_k[y] = A_k[y - 1] + A_(k-1)[y]     (k = 2..n, vectorised)
    S_n[y] = C_x^n A_n[y]                                   (n chained running sums along x)

``g`` is the offset (``paper``) or quantised (``wrap``) image, formed per texel; ``A_1..A_n``
are one row each (they stay in L1/L2).  The column step is element-wise over the ``M * C``
values of a row, so it vectorises; the row step is ``n`` register-resident running sums per
channel.  The table is only written, with non-temporal stores (no read-for-ownership of the
output lines), so the traffic is one read of the image and one write of the table (1R1W).

**Several orders at once** (:func:`build_many_into`): tables whose plans share the input
transform (``paper``: the same offset; ``wrap``: the same step, offset and word size) share
``A_1..A_n`` and each writes ``C_x^k A_k`` in the same sweep: one read of the image for all
of them, and the cost of orders 1 + 2 + 3 is little more than that of order 3 alone.

**Row bands on several cores.**  The state of the sweep before row ``y0`` is exactly the rows
``A_k[y0 - 1]``, which depend on the input alone.  Band ``b`` (rows ``[y_b, y_(b+1))``) first
runs the column step alone over rows ``[0, y_b)`` (no row scan, no stores: a cheap vectorised
reduce) and then sweeps its own rows; bands run concurrently on a thread pool (the kernels
release the GIL).  The reduce repeats the same additions in the same order as a single sweep,
so every table, ``paper`` included, is bit-identical whatever the number of threads.  Band
boundaries balance reduce + sweep per thread (:func:`band_starts`).

Exactness: integer (``wrap``) tables are exact modulo 2^64 / 2^128, so bit-identical to the
reference.  Order-1 ``paper`` tables are too (the same sequential column then row sums as
numpy's cumsum); orders 2-3 associate differently (``C_x^n C_y^n`` against ``(C_x C_y)^n``),
within ``gamma_k * sum|terms|`` all the same (docs/backends.md).

Quantisation is :func:`satbake.sat.quantise` per texel: ``rint(float64(F) / step) - m``.  Only
1-4 channels are compiled (:func:`supports`); the CPU backend uses the reference otherwise.
Kernels are compiled once per process (``cache=True`` keeps them on disk beside this module).
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

try:
    import numba
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic
except ImportError:  # the backend falls back to the numpy reference
    numba = None  # type: ignore[assignment]

from satbake.sat import EncodingPlan

ENCODINGS = ("paper", "wrap")
AVAILABLE = numba is not None
MAX_THREADS = 16
MIN_BAND_ROWS = 64
"""Rows below which a table is built by one thread (thread start-up would dominate)."""
REDUCE_COST = {32: 0.25, 64: 0.25, 128: 0.45}
"""Cost of the column step alone relative to a full sweep, by word size (measured at 2048^2 RGB:
0.14-0.25 for float32 / 64-bit, 0.46-0.48 for 128-bit); it places the band boundaries."""


def _jit(fn):
    return numba.njit(cache=True, nogil=True, boundscheck=False)(fn) if numba else fn


def _inline(fn):
    return numba.njit(inline="always")(fn) if numba else fn


_stream: Any
_fence: Any

if numba is not None:

    def _stream_typing(typingctx, arr, idx, val):
        """``arr[idx] = val`` as a non-temporal store (1-D C-contiguous ``arr``; no RFO)."""
        if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.layout == "C"):
            return None
        sig = types.void(arr, types.intp, arr.dtype)

        def codegen(context, builder, signature, args):
            aryty = signature.args[0]
            ary = context.make_array(aryty)(context, builder, args[0])
            index = context.cast(builder, args[1], signature.args[1], types.intp)
            ptr = builder.gep(ary.data, [index], inbounds=True)
            store = builder.store(args[2], ptr)
            one = builder.module.add_metadata([ir.Constant(ir.IntType(32), 1)])
            store.set_metadata("nontemporal", one)
            return context.get_dummy_value()

        return sig, codegen

    def _fence_typing(typingctx):
        """A sequentially consistent fence: orders the streaming stores before the return."""
        sig = types.void()

        def codegen(context, builder, signature, args):
            builder.fence("seq_cst")
            return context.get_dummy_value()

        return sig, codegen

    _stream = intrinsic(_stream_typing)
    _fence = intrinsic(_fence_typing)

else:  # pragma: no cover - only without numba, where nothing here is compiled
    _stream = _fence = None


# -- the column step: A_1 += g[y]; A_k += A_(k-1), element-wise over one row of M * C values --


@_jit
def _column_f32(row, offset, cols, n):
    """paper: ``cols[k]`` (float32 ``[n, L]``) += the cascade of ``row - offset``."""
    size = cols.shape[1]
    if n == 1:
        for i in range(size):
            cols[0, i] += row[i] - offset[i]
    elif n == 2:
        for i in range(size):
            a = cols[0, i] + (row[i] - offset[i])
            cols[0, i] = a
            cols[1, i] += a
    else:
        for i in range(size):
            a = cols[0, i] + (row[i] - offset[i])
            cols[0, i] = a
            b = cols[1, i] + a
            cols[1, i] = b
            cols[2, i] += b


@_inline
def _q64(f, inv_step, offset_q):
    """satbake.sat.quantise of one texel as uint64 (two's complement of the int64).

    step is a power of two, so F / step == F * (1 / step) exactly (no float64 over/underflow
    for float32 F and the plan's step range): the same value without a division.
    """
    return np.uint64(np.int64(np.rint(np.float64(f) * inv_step)) - offset_q)


@_jit
def _column_u64(row, inv_step, offset_q, cols, n):
    """wrap, 64 bits: ``cols[k]`` (uint64 ``[n, L]``) += the cascade of ``quantise(row)``."""
    size = cols.shape[1]
    if n == 1:
        for i in range(size):
            cols[0, i] += _q64(row[i], inv_step[i], offset_q[i])
    elif n == 2:
        for i in range(size):
            a = cols[0, i] + _q64(row[i], inv_step[i], offset_q[i])
            cols[0, i] = a
            cols[1, i] += a
    else:
        for i in range(size):
            a = cols[0, i] + _q64(row[i], inv_step[i], offset_q[i])
            cols[0, i] = a
            b = cols[1, i] + a
            cols[1, i] = b
            cols[2, i] += b


@_inline
def _add128(a_lo, a_hi, b_lo, b_hi):
    lo = a_lo + b_lo
    return lo, a_hi + b_hi + (np.uint64(1) if lo < a_lo else np.uint64(0))


@_inline
def _q128(f, inv_step, offset_q):
    """satbake.sat.quantise of one texel as the (low, high) words of its 128-bit value."""
    lo = _q64(f, inv_step, offset_q)
    return lo, np.uint64(np.int64(lo) >> np.int64(63))  # sign extension


@_jit
def _column_u128(row, inv_step, offset_q, cols, n):
    """wrap, 128 bits: ``cols[k, 0 / 1]`` (uint64 ``[n, 2, L]``: low, high words) += cascade."""
    size = cols.shape[2]
    if n == 1:
        for i in range(size):
            lo, hi = _q128(row[i], inv_step[i], offset_q[i])
            lo, hi = _add128(cols[0, 0, i], cols[0, 1, i], lo, hi)
            cols[0, 0, i] = lo
            cols[0, 1, i] = hi
    elif n == 2:
        for i in range(size):
            lo, hi = _q128(row[i], inv_step[i], offset_q[i])
            lo, hi = _add128(cols[0, 0, i], cols[0, 1, i], lo, hi)
            cols[0, 0, i] = lo
            cols[0, 1, i] = hi
            lo, hi = _add128(cols[1, 0, i], cols[1, 1, i], lo, hi)
            cols[1, 0, i] = lo
            cols[1, 1, i] = hi
    else:
        for i in range(size):
            lo, hi = _q128(row[i], inv_step[i], offset_q[i])
            lo, hi = _add128(cols[0, 0, i], cols[0, 1, i], lo, hi)
            cols[0, 0, i] = lo
            cols[0, 1, i] = hi
            lo, hi = _add128(cols[1, 0, i], cols[1, 1, i], lo, hi)
            cols[1, 0, i] = lo
            cols[1, 1, i] = hi
            lo, hi = _add128(cols[2, 0, i], cols[2, 1, i], lo, hi)
            cols[2, 0, i] = lo
            cols[2, 1, i] = hi


# -- the row step: S_k[y] = C_x^k A_k[y], k running sums per channel (register tuples) ---------


@_inline
def _run(a, run, k):
    """Push ``a`` through ``k`` chained running sums; returns (the k-th sum, new state)."""
    r1, r2, r3 = run
    r1 += a
    if k == 1:
        return r1, (r1, r2, r3)
    r2 += r1
    if k == 2:
        return r2, (r1, r2, r3)
    r3 += r2
    return r3, (r1, r2, r3)


@_jit
def _rows(col, out, k, ch, z):
    """``out`` (1-D, ``M * C``) = C_x^k of ``col`` per channel; float32 or uint64 (zero ``z``).

    Compiled per literal ``k`` and ``ch`` (dead branches pruned: a runtime order or channel
    count in this loop costs 2-7x).
    """
    numba.literally(k)
    numba.literally(ch)
    t0 = t1 = t2 = t3 = (z, z, z)
    for x in range(col.shape[0] // ch):
        i = x * ch
        v, t0 = _run(col[i], t0, k)
        _stream(out, i, v)
        if ch > 1:
            v, t1 = _run(col[i + 1], t1, k)
            _stream(out, i + 1, v)
        if ch > 2:
            v, t2 = _run(col[i + 2], t2, k)
            _stream(out, i + 2, v)
        if ch > 3:
            v, t3 = _run(col[i + 3], t3, k)
            _stream(out, i + 3, v)


@_inline
def _run128(lo, hi, run, k):
    """_run on (low, high) uint64 pairs modulo 2^128."""
    l1, h1, l2, h2, l3, h3 = run
    l1, h1 = _add128(l1, h1, lo, hi)
    if k == 1:
        return l1, h1, (l1, h1, l2, h2, l3, h3)
    l2, h2 = _add128(l2, h2, l1, h1)
    if k == 2:
        return l2, h2, (l1, h1, l2, h2, l3, h3)
    l3, h3 = _add128(l3, h3, l2, h2)
    return l3, h3, (l1, h1, l2, h2, l3, h3)


@_jit
def _rows128(col, out, k, ch):
    """``out`` (1-D, ``2 M C``: low, high words per value) = C_x^k of ``col`` (``[2, M C]``)."""
    numba.literally(k)
    numba.literally(ch)
    z = np.uint64(0)
    t0 = t1 = t2 = t3 = (z, z, z, z, z, z)
    for x in range(col.shape[1] // ch):
        i = x * ch
        lo, hi, t0 = _run128(col[0, i], col[1, i], t0, k)
        _stream(out, 2 * i, lo)
        _stream(out, 2 * i + 1, hi)
        if ch > 1:
            lo, hi, t1 = _run128(col[0, i + 1], col[1, i + 1], t1, k)
            _stream(out, 2 * i + 2, lo)
            _stream(out, 2 * i + 3, hi)
        if ch > 2:
            lo, hi, t2 = _run128(col[0, i + 2], col[1, i + 2], t2, k)
            _stream(out, 2 * i + 4, lo)
            _stream(out, 2 * i + 5, hi)
        if ch > 3:
            lo, hi, t3 = _run128(col[0, i + 3], col[1, i + 3], t3, k)
            _stream(out, 2 * i + 6, lo)
            _stream(out, 2 * i + 7, hi)


@_jit
def _rows_any(col, out, k, ch, z):
    """_rows with literal ``k`` (from the caller) and ``ch`` (dispatched here)."""
    numba.literally(k)
    if ch == 1:
        _rows(col, out, k, 1, z)
    elif ch == 2:
        _rows(col, out, k, 2, z)
    elif ch == 3:
        _rows(col, out, k, 3, z)
    else:
        _rows(col, out, k, 4, z)


@_jit
def _rows128_any(col, out, k, ch):
    """_rows128 with literal ``k`` (from the caller) and ``ch`` (dispatched here)."""
    numba.literally(k)
    if ch == 1:
        _rows128(col, out, k, 1)
    elif ch == 2:
        _rows128(col, out, k, 2)
    elif ch == 3:
        _rows128(col, out, k, 3)
    else:
        _rows128(col, out, k, 4)


# -- one band: reduce rows [0, y0), then sweep rows [y0, y1) -------------------------------------
# ``image`` is [M, M * C] float32; ``outs[k - 1]`` is the order-k table as [M, M * C (* 2)], a
# placeholder where bit k - 1 of ``want`` is clear; ``n`` is the highest order wanted.


@_jit
def _band_f32(image, offset, n, want, outs, ch, y0, y1):
    cols = np.zeros((n, image.shape[1]), dtype=np.float32)
    for y in range(y0):
        _column_f32(image[y], offset, cols, n)
    for y in range(y0, y1):
        _column_f32(image[y], offset, cols, n)
        if want & 1:
            _rows_any(cols[0], outs[0][y], 1, ch, np.float32(0.0))
        if want & 2:
            _rows_any(cols[1], outs[1][y], 2, ch, np.float32(0.0))
        if want & 4:
            _rows_any(cols[2], outs[2][y], 3, ch, np.float32(0.0))
    _fence()


@_jit
def _band_u64(image, inv_step, offset_q, n, want, outs, ch, y0, y1):
    cols = np.zeros((n, image.shape[1]), dtype=np.uint64)
    for y in range(y0):
        _column_u64(image[y], inv_step, offset_q, cols, n)
    for y in range(y0, y1):
        _column_u64(image[y], inv_step, offset_q, cols, n)
        if want & 1:
            _rows_any(cols[0], outs[0][y], 1, ch, np.uint64(0))
        if want & 2:
            _rows_any(cols[1], outs[1][y], 2, ch, np.uint64(0))
        if want & 4:
            _rows_any(cols[2], outs[2][y], 3, ch, np.uint64(0))
    _fence()


@_jit
def _band_u128(image, inv_step, offset_q, n, want, outs, ch, y0, y1):
    cols = np.zeros((n, 2, image.shape[1]), dtype=np.uint64)
    for y in range(y0):
        _column_u128(image[y], inv_step, offset_q, cols, n)
    for y in range(y0, y1):
        _column_u128(image[y], inv_step, offset_q, cols, n)
        if want & 1:
            _rows128_any(cols[0], outs[0][y], 1, ch)
        if want & 2:
            _rows128_any(cols[1], outs[1][y], 2, ch)
        if want & 4:
            _rows128_any(cols[2], outs[2][y], 3, ch)
    _fence()


# -- host side -------------------------------------------------------------------------------------


def default_threads() -> int | None:
    """``$SATBAKE_CPU_THREADS`` as an int, or None (unset: :func:`threads_for` decides)."""
    env = os.environ.get("SATBAKE_CPU_THREADS")
    if not env:
        return None
    try:
        value = int(env)
    except ValueError:
        raise ValueError(f"SATBAKE_CPU_THREADS must be an integer, not {env!r}") from None
    if value < 1:
        raise ValueError(f"SATBAKE_CPU_THREADS must be >= 1, not {value}")
    return min(value, MAX_THREADS)


def word_bits(plan: EncodingPlan) -> int:
    """Bits per stored value: 32 (paper) or the wrap plan's 64 / 128."""
    return 32 if plan.encoding == "paper" else plan.bits


def threads_for(plan: EncodingPlan, threads: int | None = None) -> int:
    """Threads for one sweep: ``threads`` if given, else all cores for 128-bit words, else 1.

    The float32 and 64-bit sweeps store about as fast as one core can stream to memory (on the
    2-core reference VM a second thread adds no store bandwidth: 100 MB of streaming stores take
    8.9 ms on one thread, 10.0 ms on two), and a second band only adds the reduce's re-read of
    the image; the 128-bit sweeps are bound by the carry arithmetic and gain 1.3-1.5x on two.
    """
    if threads is not None:
        return max(1, min(int(threads), MAX_THREADS))
    if word_bits(plan) == 128:
        return max(1, min(os.cpu_count() or 1, MAX_THREADS))
    return 1


def band_starts(rows: int, threads: int, reduce_cost: float = 0.25) -> list[int]:
    """First rows of the bands, plus ``rows``: thread b costs ``reduce_cost * y_b + band rows``.

    Equal costs K give ``y_(b+1) = K + (1 - reduce_cost) y_b``; K is chosen so ``y_T = rows``.
    """
    threads = max(1, min(threads, rows // MIN_BAND_ROWS))
    keep = 1.0 - reduce_cost
    # y_T = K * (1 + keep + ... + keep^(T-1))
    k = rows / sum(keep**i for i in range(threads))
    starts, y = [0], 0.0
    for _ in range(threads - 1):
        y = k + keep * y
        starts.append(min(rows, round(y)))
    starts.append(rows)
    return sorted(set(starts))


_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


def _pool(threads: int) -> ThreadPoolExecutor:
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or threads > _POOL_SIZE:
            if _POOL is not None:
                _POOL.shutdown(wait=True)
            _POOL = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="satbake-cpu")
            _POOL_SIZE = threads
        return _POOL


def supports(image: np.ndarray, plan: EncodingPlan) -> bool:
    """True if the fast path can build this table (numba present, 1-4 channels, paper / wrap)."""
    return (
        AVAILABLE
        and image.ndim == 3
        and image.shape[0] >= 1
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


def shared_input(a: EncodingPlan, b: EncodingPlan) -> bool:
    """True if two plans transform the image identically (so one sweep can build both)."""
    if a.encoding != b.encoding or not np.array_equal(a.offset, b.offset):
        return False
    if a.encoding == "wrap":
        assert a.step is not None and b.step is not None
        assert a.offset_q is not None and b.offset_q is not None
        return (
            a.bits == b.bits
            and np.array_equal(a.step, b.step)
            and np.array_equal(a.offset_q, b.offset_q)
        )
    return True


def groups(plans: Sequence[EncodingPlan]) -> list[list[int]]:
    """Indices of ``plans`` in sweeps: plans sharing the input transform and distinct orders."""
    out: list[list[int]] = []
    for i, plan in enumerate(plans):
        for group in out:
            first = plans[group[0]]
            if shared_input(first, plan) and all(plans[j].order != plan.order for j in group):
                group.append(i)
                break
        else:
            out.append([i])
    return out


def _params(image: np.ndarray, plan: EncodingPlan) -> tuple[np.ndarray, ...]:
    """Per-value rows (``M * C``) of the input transform: offset, or (1 / step, m)."""
    width, ch = image.shape[1], image.shape[2]
    if plan.encoding == "paper":
        return (np.tile(plan.offset.astype(np.float32), width),)
    assert plan.step is not None and plan.offset_q is not None
    inv_step = 1.0 / np.asarray(plan.step, dtype=np.float64)
    if not np.all(np.frexp(inv_step)[0] == 0.5):
        raise ValueError("wrap steps must be powers of two")
    offset_q = np.asarray(plan.offset_q, dtype=np.int64)
    assert inv_step.shape == (ch,) and offset_q.shape == (ch,)
    return np.tile(inv_step, width), np.tile(offset_q, width)


def _sweep(
    image: np.ndarray,
    plans: Sequence[EncodingPlan],
    outs: Sequence[np.ndarray],
    threads: int,
) -> None:
    """One sweep building every table of ``plans`` (shared input transform, distinct orders)."""
    plan = plans[0]
    rows, width, ch = image.shape
    flat = image.reshape(rows, width * ch)
    n = max(p.order for p in plans)
    want = 0
    slots: list[np.ndarray | None] = [None, None, None]
    for p, out in zip(plans, outs, strict=True):
        want |= 1 << (p.order - 1)
        slots[p.order - 1] = out.reshape(rows, -1)
    placeholder = next(s for s in slots if s is not None)[:1]
    tables = tuple(s if s is not None else placeholder for s in slots)
    params = _params(image, plan)
    kernel = {32: _band_f32, 64: _band_u64, 128: _band_u128}[word_bits(plan)]

    def band(y0: int, y1: int) -> None:
        kernel(flat, *params, n, want, tables, ch, y0, y1)

    starts = band_starts(rows, threads, REDUCE_COST[word_bits(plan)])
    if len(starts) <= 2:
        band(0, rows)
        return
    pool = _pool(len(starts) - 1)
    futures = [pool.submit(band, y0, y1) for y0, y1 in itertools.pairwise(starts)]
    for future in futures:
        future.result()


def _check(image: np.ndarray, plan: EncodingPlan, out: np.ndarray) -> None:
    if numba is None:
        raise ImportError("numba is not installed")
    if not supports(image, plan):
        raise ValueError(f"the fast CPU path cannot build {plan.encoding} of shape {image.shape}")
    if not (image.dtype == np.float32 and image.flags.c_contiguous):
        raise ValueError("the fast CPU path needs a C-contiguous float32 image")
    want = empty_table(image, plan)
    if out.shape != want.shape or out.dtype != want.dtype or not out.flags.c_contiguous:
        raise ValueError(f"table storage must be C-contiguous {want.dtype}{want.shape}")


def build_many_into(
    image: np.ndarray,
    plans: Sequence[EncodingPlan],
    outs: Sequence[np.ndarray],
    threads: int | None = None,
) -> None:
    """Build the table of each plan into ``empty_table()`` storage, fusing what can be fused.

    Plans that share the input transform (:func:`groups`) are built in one sweep, in row bands
    on :func:`threads_for` threads (``threads``, else ``$SATBAKE_CPU_THREADS``, else by word
    size).  The result does not depend on the number of threads.
    """
    if len(plans) != len(outs):
        raise ValueError("one output array per plan")
    for plan, out in zip(plans, outs, strict=True):
        _check(image, plan, out)
    if threads is None:
        threads = default_threads()
    for group in groups(plans):
        members = [plans[i] for i in group]
        _sweep(image, members, [outs[i] for i in group], threads_for(members[0], threads))


def build_into(
    image: np.ndarray, plan: EncodingPlan, out: np.ndarray, threads: int | None = None
) -> None:
    """Build the table of a C-contiguous float32 ``[M, M, C]`` image into ``empty_table()``."""
    build_many_into(image, [plan], [out], threads)


def as_reference_layout(table: np.ndarray, plan: EncodingPlan) -> np.ndarray:
    """View storage as :func:`~satbake.sat.reference_table` returns it (uint32 limbs for wrap)."""
    if plan.encoding == "paper":
        return table
    return table.view(np.uint32).reshape((*table.shape[:3], plan.limbs))


def build_many(
    image: np.ndarray, plans: Sequence[EncodingPlan], threads: int | None = None
) -> list[np.ndarray]:
    """The raw tables of ``image``, one per plan, as :func:`satbake.sat.reference_table`."""
    img = np.ascontiguousarray(image, dtype=np.float32)
    outs = [empty_table(img, plan) for plan in plans]
    build_many_into(img, plans, outs, threads)
    return [as_reference_layout(out, plan) for out, plan in zip(outs, plans, strict=True)]


def build_table(image: np.ndarray, plan: EncodingPlan, threads: int | None = None) -> np.ndarray:
    """The raw table of ``image`` exactly as :func:`satbake.sat.reference_table` defines it."""
    return build_many(image, [plan], threads)[0]
