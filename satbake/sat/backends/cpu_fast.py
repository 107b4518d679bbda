"""Compiled CPU table builds: column cascades, serial row scans, parallel row bands.

The reference (:func:`satbake.sat.tables.reference_table`) computes, ``order`` times, a
cumulative sum down the columns and then along the rows of the whole array,
``S_n = (C_x C_y)^n g``.  The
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

Quantisation is :func:`satbake.sat.tables.quantise` per texel: ``rint(float64(F) / step) - m``.
Only 1-4 channels are compiled (:func:`supports`); the CPU backend uses the reference otherwise.
The kernels are C++ compiled ahead of time (``native/sat_sweep.cpp``, one instance per order
and channel count); each call sweeps one band on one thread.  A row is swept in strips (the
column step of a strip, then its row steps, which read its sums from L1); on x86-64 the row
steps of orders 2-3 keep the channels in vector lanes (the same additions per channel).
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from satbake import native
from satbake.sat.tables import EncodingPlan

FAST_ENCODINGS = ("paper", "wrap")
MAX_THREADS = 16
MIN_BAND_ROWS = 64
"""Rows below which a table is built by one thread (thread start-up would dominate)."""
REDUCE_COST = {32: 0.25, 64: 0.25, 128: 0.45}
"""Cost of the column step alone relative to a full sweep, by word size (measured at 2048^2 RGB:
0.14-0.25 for float32 / 64-bit, 0.46-0.48 for 128-bit); it places the band boundaries."""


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
    """True if the fast path can build this table (1-4 channels, paper / wrap)."""
    return (
        image.ndim == 3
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
    raise ValueError(f"the fast CPU path builds {FAST_ENCODINGS}, not {plan.encoding!r}")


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
    """The input transform per channel: offset (float32), or (1 / step, m) (float64, int64)."""
    ch = image.shape[2]
    if plan.encoding == "paper":
        return (np.ascontiguousarray(plan.offset, dtype=np.float32),)
    assert plan.step is not None and plan.offset_q is not None
    inv_step = 1.0 / np.asarray(plan.step, dtype=np.float64)
    if not np.all(np.frexp(inv_step)[0] == 0.5):
        raise ValueError("wrap steps must be powers of two")
    offset_q = np.asarray(plan.offset_q, dtype=np.int64)
    assert inv_step.shape == (ch,) and offset_q.shape == (ch,)
    return np.ascontiguousarray(inv_step), np.ascontiguousarray(offset_q)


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
    slots: list[np.ndarray | None] = [None, None, None]  # the order-k table at k - 1, or None
    for p, out in zip(plans, outs, strict=True):
        slots[p.order - 1] = out.reshape(rows, -1)
    params = _params(image, plan)
    kernels = native.load("sat_sweep")
    kernel = {32: kernels.sweep_paper, 64: kernels.sweep_wrap64, 128: kernels.sweep_wrap128}[
        word_bits(plan)
    ]

    def band(y0: int, y1: int) -> None:
        kernel(flat, *params, *slots, y0, y1)

    starts = band_starts(rows, threads, REDUCE_COST[word_bits(plan)])
    if len(starts) <= 2:
        band(0, rows)
        return
    pool = _pool(len(starts) - 1)
    futures = [pool.submit(band, y0, y1) for y0, y1 in itertools.pairwise(starts)]
    for future in futures:
        future.result()


def _check(image: np.ndarray, plan: EncodingPlan, out: np.ndarray) -> None:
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
    """View storage as :func:`~satbake.sat.tables.reference_table` returns it (uint32 limbs for
    wrap)."""
    if plan.encoding == "paper":
        return table
    return table.view(np.uint32).reshape((*table.shape[:3], plan.limbs))


def build_many(
    image: np.ndarray, plans: Sequence[EncodingPlan], threads: int | None = None
) -> list[np.ndarray]:
    """The raw tables of ``image``, one per plan, as :func:`satbake.sat.tables.reference_table`."""
    img = np.ascontiguousarray(image, dtype=np.float32)
    outs = [empty_table(img, plan) for plan in plans]
    build_many_into(img, plans, outs, threads)
    return [as_reference_layout(out, plan) for out, plan in zip(outs, plans, strict=True)]


def build_table(image: np.ndarray, plan: EncodingPlan, threads: int | None = None) -> np.ndarray:
    """The raw table of ``image`` exactly as :func:`satbake.sat.tables.reference_table` defines
    it."""
    return build_many(image, [plan], threads)[0]
