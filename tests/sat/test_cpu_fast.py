"""The compiled CPU sweep's own code paths: fused multi-order builds and parallel row bands.

``tests/sat/test_backends.py`` checks ``CPUBackend.build`` against the reference; here the same
checks cover what a single ``build`` does not reach: ``build_many`` (plans that share an input
transform built in one sweep, mixed with plans that do not), and row bands on 1-3 threads with
band boundaries forced onto small and odd sizes (``MIN_BAND_ROWS`` lowered), up to 2048^2.

* ``wrap`` (64- and 128-bit words, every order): bit-identical to ``reference_table``.
* ``paper``: within the float bound of ``tests/sat/test_backends.py`` (order 1: bit-identical, the
  same sequential sums as numpy), and bit-identical across thread counts and between fused and
  separate builds (the sweep performs the same operations in the same order either way).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from satbake.sat import backends
from satbake.sat.backends import cpu_fast
from satbake.sat.backends.cpu import CPUBackend
from satbake.sat.tables import U32, U64, EncodingPlan, gamma, plan_encoding, reference_table
from tests.helpers import images

SEED = 20261214

INPUTS = {
    "lognormal": lambda m, c: images.lognormal(np.random.default_rng(SEED + m), m, c),
    "sun": lambda m, c: images.sun(m, 1e6, c),
    "constant": lambda m, c: images.constant(m, 0.3, c),
    "checkerboard": lambda m, c: images.checkerboard(m, 1e4, c),
}


def plans_of(image: np.ndarray, encoding: str) -> list[EncodingPlan]:
    """Orders 1-3; for wrap also every order with 128-bit words (same step: more headroom)."""
    max_width = max(1, image.shape[0] // 8)
    plans = [plan_encoding(image, order, encoding, max_width) for order in (1, 2, 3)]
    if encoding == "wrap":
        plans += [dataclasses.replace(p, bits=128) for p in plans if p.bits == 64]
        plans += [dataclasses.replace(p, bits=64) for p in plans if p.order == 1 and p.bits != 64]
    return plans


def paper_tolerance(image: np.ndarray, plan: EncodingPlan) -> tuple[np.ndarray, np.ndarray]:
    """(float64 table of g = fl(F - mu), tolerance): the bound of tests/sat/test_backends.py."""
    g = (image - plan.offset.astype(np.float32)).astype(np.float64)
    t64, a64, count = g, np.abs(g), np.ones_like(g)
    for _ in range(plan.order):
        t64 = np.cumsum(np.cumsum(t64, axis=0), axis=1)
        a64 = np.cumsum(np.cumsum(a64, axis=0), axis=1)
        count = np.cumsum(np.cumsum(count, axis=0), axis=1)
    k = 2 * plan.order * image.shape[0] + 1
    g32, g64 = gamma(k, U32), gamma(k, U64)
    return t64, (g32 + g64) * a64 * (1 + 2 * g64) + k * count * 2.0**-126


def check(image: np.ndarray, plan: EncodingPlan, table: np.ndarray, what: str) -> None:
    ref = reference_table(image, plan)
    if plan.encoding == "wrap" or plan.order == 1:
        assert table.dtype == ref.dtype and table.shape == ref.shape, what
        if not np.array_equal(table, ref):
            bad = np.argwhere(table != ref)
            raise AssertionError(f"{what}: {len(bad)} values differ, first at {tuple(bad[0])}")
        return
    t64, tol = paper_tolerance(image, plan)
    err = np.abs(table.astype(np.float64) - t64)
    # Tolerance: the gamma bound (any summation order obeys it; tests/sat/test_backends.py).
    assert np.all(err <= tol), f"{what}: worst err/bound {np.max(err / np.maximum(tol, 1e-300))}"


@pytest.fixture
def small_bands(monkeypatch: Any) -> None:
    """Allow bands of 4 rows, so small and odd sizes split into several bands."""
    monkeypatch.setattr(cpu_fast, "MIN_BAND_ROWS", 4)


@pytest.mark.parametrize("kind", list(INPUTS))
@pytest.mark.parametrize("encoding", ["paper", "wrap"])
@pytest.mark.parametrize(("size", "channels"), [(1, 3), (5, 1), (37, 3), (64, 2), (129, 4)])
def test_fused_and_banded_builds_match_the_reference(
    small_bands: None, kind: str, encoding: str, size: int, channels: int
) -> None:
    image = INPUTS[kind](size, channels)
    plans = plans_of(image, encoding)
    separate: dict[tuple[int, int], np.ndarray] = {}
    for threads in (1, 2, 3):
        fused = cpu_fast.build_many(image, plans, threads)
        for plan, table in zip(plans, fused, strict=True):
            what = f"{kind} {size}^2x{channels} {encoding}{plan.bits} o{plan.order} t{threads}"
            check(image, plan, table, what)
            key = (plan.order, plan.bits)
            one = cpu_fast.build_table(image, plan, threads)
            assert np.array_equal(one, table), f"{what}: fused != separate build"
            separate.setdefault(key, one)
            assert np.array_equal(separate[key], table), f"{what}: depends on the thread count"


@pytest.mark.parametrize(("size", "channels"), [(37, 3), (20, 4), (9, 2), (16, 1)])
def test_fine_steps_and_unaligned_storage_match_the_reference(size: int, channels: int) -> None:
    """Quantised values up to 2^62 (the kernels' exact float64 conversions: below 2^51, below
    2^63, and bands that need both), tables in storage that is not 16-byte aligned (the kernels'
    scalar streaming stores)."""
    rng = np.random.default_rng(SEED + size)
    image = rng.uniform(-4e3, 4e3, (size, size, channels)).astype(np.float32)
    image[size // 2] *= 2.0**9  # one row 2^9 times larger: strips of both kinds in one band
    base = plan_encoding(image, 1, "wrap")
    plans = [
        dataclasses.replace(base, order=order, bits=bits, step=np.full(channels, step))
        for step in (2.0**-8, 2.0**-30, 2.0**-41)
        for bits in (64, 128)
        for order in (1, 2, 3)
    ]
    plans += [plan_encoding(image, order, "paper") for order in (1, 2, 3)]
    for shift in (0, 1):
        outs = []
        for plan in plans:
            storage = cpu_fast.empty_table(image, plan)
            words = np.empty(storage.size + 1, dtype=storage.dtype)[shift:][: storage.size]
            outs.append(words.reshape(storage.shape))
        for threads in (1, 2):
            cpu_fast.build_many_into(image, plans, outs, threads)
            for plan, out in zip(plans, outs, strict=True):
                what = f"{plan.encoding}{plan.bits} o{plan.order} step {plan.step} shift {shift}"
                check(image, plan, cpu_fast.as_reference_layout(out, plan), what)


def test_groups_fuse_only_shared_transforms() -> None:
    image = images.lognormal(np.random.default_rng(SEED), 32, 3)
    paper = plans_of(image, "paper")
    assert cpu_fast.groups(paper) == [[0, 1, 2]]
    wrap = [plan_encoding(image, order, "wrap") for order in (1, 2, 3)]
    same_step = dataclasses.replace(wrap[0], order=2)
    groups = cpu_fast.groups([*wrap, same_step, wrap[0]])
    assert [0, 3] in groups and [4] in groups  # the same order twice never shares a sweep
    assert sorted(i for g in groups for i in g) == list(range(5))


@pytest.mark.parametrize("threads", [1, 2, 3, 8])
@pytest.mark.parametrize("rows", [64, 127, 2048, 2049])
def test_band_starts_cover_the_rows(threads: int, rows: int) -> None:
    for cost in (0.0, 0.25, 0.45):
        starts = cpu_fast.band_starts(rows, threads, cost)
        assert starts[0] == 0 and starts[-1] == rows
        assert np.all(np.diff(starts) > 0)
        assert len(starts) - 1 <= max(1, min(threads, rows // cpu_fast.MIN_BAND_ROWS))
        if cost == 0.0 and len(starts) > 2:  # no reduce: equal bands
            sizes = np.diff(starts)
            assert sizes.max() - sizes.min() <= 1


def test_threads_setting(monkeypatch: Any) -> None:
    plan64 = plan_encoding(images.constant(8, 0.5, 1), 1, "wrap")
    monkeypatch.delenv("SATBAKE_CPU_THREADS", raising=False)
    assert cpu_fast.default_threads() is None
    assert cpu_fast.threads_for(plan64) == 1
    assert cpu_fast.threads_for(dataclasses.replace(plan64, bits=128)) >= 1
    assert cpu_fast.threads_for(plan64, 3) == 3
    monkeypatch.setenv("SATBAKE_CPU_THREADS", "2")
    assert cpu_fast.default_threads() == 2
    assert "2 thread" in CPUBackend().device()
    monkeypatch.setenv("SATBAKE_CPU_THREADS", "0")
    with pytest.raises(ValueError):
        cpu_fast.default_threads()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["lognormal", "sun", "checkerboard"])
def test_2048_fused_two_threads_matches_the_reference(kind: str) -> None:
    """2048^2 (one channel): two bands, 64- and 128-bit carries over 2048 rows, fused orders."""
    image = INPUTS[kind](2048, 1)
    wrap = [plan_encoding(image, order, "wrap", 256) for order in (1, 2, 3)]
    plans = [*wrap, dataclasses.replace(wrap[0], bits=128), plan_encoding(image, 1, "paper", 256)]
    for plan, table in zip(plans, cpu_fast.build_many(image, plans, 2), strict=True):
        check(image, plan, table, f"{kind} 2048 {plan.encoding}{plan.bits} o{plan.order}")


def test_backend_build_many_and_fallback() -> None:
    image = INPUTS["sun"](40, 3)
    plans = [*plans_of(image, "paper"), *plans_of(image, "wrap")]
    cpu = CPUBackend(impl="fast", threads=2)
    tables = backends.build_many(cpu, image, plans)
    assert [t.plan for t in tables] == plans
    for plan, table in zip(plans, tables, strict=True):
        check(image, plan, table.data, f"backend {plan.encoding}{plan.bits} o{plan.order}")
        assert "streaming sweep" in table.device and table.timings["build_s"] >= 0

    class OneAtATime:
        name = "one"

        def build(self, image: np.ndarray, plan: EncodingPlan) -> Any:
            return cpu.build(image, plan)

    looped = backends.build_many(OneAtATime(), image, plans)  # type: ignore[arg-type]
    for a, b in zip(tables, looped, strict=True):
        assert np.array_equal(a.data, b.data)
    wide = images.lognormal(np.random.default_rng(SEED), 16, 5)  # 5 channels: the reference
    (table,) = cpu.build_many(wide, [plan_encoding(wide, 2, "wrap")])
    assert "reference" in table.device
