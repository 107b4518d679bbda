"""Every backend reproduces the CPU reference (``satbake.sat.tables.reference_table``).

* ``wrap`` tables must be bit-identical (``np.array_equal``): integer sums modulo 2^64 / 2^128 do
  not depend on the summation order (sat-math.md 3.2), and the quantisation is exact.
* ``paper`` (float32) tables must lie within the rigorous float bound.  Every backend starts from
  the same float32 ``g = fl(F - mu)`` (one correctly rounded subtraction) and adds in some order;
  each term of an entry of S_n passes through at most 2 n (M - 1) roundings (n row and n column
  prefix sums, any parenthesisation), so ``|T - E| <= gamma_k A`` with ``E`` the exact table,
  ``A = (C_x C_y)^n |g|`` and ``k = 2 n M + 1`` (Higham 2002, 4.2; the k sat.py uses).  Against the
  float64 table ``T64`` of the same ``g`` (itself within ``gamma64_k A``):

      |T - T64| <= (gamma32_k + gamma64_k) * A64 * (1 + 2 gamma64_k) + k * Q * 2^-126

  ``A64`` is ``A`` computed in float64 (positive terms, relative error <= gamma64_k), and the last
  term allows flush-to-zero of subnormal partial sums on GPUs (<= 2^-126 per rounding, Q =
  ``(C_x C_y)^n 1`` terms per entry).

Backends: cpu-reference, cpu-fast (compiled), gl-scan, gl-rd (paper only), cl; plus the code paths
a software device would not take by default (gl "gpu" profile with chunked column scans and
banded SSBO ranges, cl "gpu" profile) on small sizes.  Sizes 64 and 512 run every input, order
and encoding with 3 channels; 2048 runs one channel, two cases per backend: wrap order 3 on the
log-normal image (128-bit) and paper order 1 on the sun.

A backend that cannot start FAILS its tests (CI runs GL on Mesa llvmpipe and OpenCL on PoCL);
set ``SATBAKE_ALLOW_MISSING_BACKENDS=1`` to skip them instead (CI never sets it).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from satbake.errors import BackendUnavailable, SettingsError
from satbake.sat import backends
from satbake.sat.tables import (
    U32,
    U64,
    EncodingPlan,
    SatTable,
    direct_filter,
    gamma,
    plan_encoding,
    reference_table,
)
from tests.helpers import images

ALLOW_MISSING = os.environ.get("SATBAKE_ALLOW_MISSING_BACKENDS") == "1"
SEED = 20261213


def _cpu(impl: str) -> Callable[[], Any]:
    def make() -> Any:
        from satbake.sat.backends.cpu import CPUBackend

        return CPUBackend(impl=impl)

    return make


def _gl(**kwargs: Any) -> Callable[[], Any]:
    def make() -> Any:
        from satbake.sat.backends.gl import GLBackend

        return GLBackend(**kwargs)

    return make


def _cl(**kwargs: Any) -> Callable[[], Any]:
    def make() -> Any:
        from satbake.sat.backends.cl import CLBackend

        return CLBackend(**kwargs)

    return make


BACKENDS: dict[str, Callable[[], Any]] = {
    "cpu-reference": _cpu("reference"),
    "cpu-fast": _cpu("fast"),
    "gl-scan": _gl(algorithm="scan"),
    "gl-rd": _gl(algorithm="rd"),
    "cl": _cl(),
}
# Non-default geometries, exercised on small inputs: 3 chunks per band, 1 KiB..64 KiB bands.
VARIANTS: dict[str, Callable[[], Any]] = {
    "gl-scan-gpu-profile": _gl(algorithm="scan", profile="gpu"),
    "gl-scan-banded": _gl(algorithm="scan", profile="gpu", chunk_rows=7, max_band_bytes=1 << 14),
    "gl-scan-banded-software": _gl(algorithm="scan", profile="software", max_band_bytes=1 << 13),
    "cl-gpu-profile": _cl(profile="gpu", chunk_rows=9),
}

_OPEN: dict[str, Any] = {}


def open_backend(name: str) -> Any:
    """The named backend, opened once per test session; FAIL (or skip, if allowed) if it can't."""
    if name not in _OPEN:
        make = BACKENDS.get(name) or VARIANTS[name]
        try:
            _OPEN[name] = make()
        except (ImportError, BackendUnavailable) as exc:
            _OPEN[name] = exc
    backend = _OPEN[name]
    if isinstance(backend, Exception):
        message = f"backend {name} cannot start: {backend}"
        if ALLOW_MISSING:
            pytest.skip(message + " (SATBAKE_ALLOW_MISSING_BACKENDS=1)")
        pytest.fail(message + "; set SATBAKE_ALLOW_MISSING_BACKENDS=1 to skip instead")
    return backend


@pytest.fixture(scope="module", autouse=True)
def _close_backends():
    yield
    for backend in _OPEN.values():
        if not isinstance(backend, Exception):
            backend.close()
    _OPEN.clear()


# -- inputs and references (cached: the same reference serves every backend) -----------------


def ties(size: int, channels: int) -> np.ndarray:
    """Values on and around rint's ties at step 1 (x.5, both signs) plus subnormals."""
    rng = np.random.default_rng(SEED + 7)
    img = (rng.integers(-40, 40, (size, size, channels)) + 0.5).astype(np.float32)
    img[1::7] = np.nextafter(img[1::7], np.float32(np.inf))  # just above the ties
    with np.errstate(under="ignore"):
        img[::5, ::3] = np.float32(1e-40)  # subnormal float32: quantises to 0 everywhere
    return img


INPUTS: dict[str, Callable[[int, int], np.ndarray]] = {
    "lognormal": lambda m, c: images.lognormal(np.random.default_rng(SEED + m), m, c),
    "sun": lambda m, c: images.sun(m, 1e6, c),
    "constant": lambda m, c: images.constant(m, 0.3, c),
    "checkerboard": lambda m, c: images.checkerboard(m, 1e4, c),
}


@functools.lru_cache(maxsize=8)
def image_of(kind: str, size: int, channels: int) -> np.ndarray:
    img = ties(size, channels) if kind == "ties" else INPUTS[kind](size, channels)
    img.setflags(write=False)
    return img


@functools.lru_cache(maxsize=8)
def plan_of(kind: str, size: int, channels: int, order: int, encoding: str) -> EncodingPlan:
    img = image_of(kind, size, channels)
    plan = plan_encoding(img, order, encoding, max_width=max(1, size // 8))
    if kind == "ties" and encoding == "wrap":  # step 1: every x.5 texel is a rint tie
        assert plan.step is not None
        m_q = np.rint(plan.offset / 1.0).astype(np.int64)
        plan = dataclasses.replace(
            plan, step=np.ones_like(plan.step), offset_q=m_q, offset=m_q * 1.0
        )
    return plan


@functools.lru_cache(maxsize=6)
def reference_of(kind: str, size: int, channels: int, order: int, encoding: str) -> np.ndarray:
    table = reference_table(
        image_of(kind, size, channels), plan_of(kind, size, channels, order, encoding)
    )
    table.setflags(write=False)
    return table


@functools.lru_cache(maxsize=4)
def float_bound(kind: str, size: int, channels: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """(float64 table of the float32 g, tolerance per entry) for a paper table (module doc)."""
    img = image_of(kind, size, channels)
    plan = plan_of(kind, size, channels, order, "paper")
    g = (img - plan.offset.astype(np.float32)).astype(np.float64)
    t64, a64, count = g, np.abs(g), np.ones_like(g)
    for _ in range(order):
        t64 = np.cumsum(np.cumsum(t64, axis=0), axis=1)
        a64 = np.cumsum(np.cumsum(a64, axis=0), axis=1)
        count = np.cumsum(np.cumsum(count, axis=0), axis=1)
    k = 2 * order * size + 1
    g32, g64 = gamma(k, U32), gamma(k, U64)
    tol = (g32 + g64) * a64 * (1 + 2 * g64) + k * count * 2.0**-126
    return t64, tol


# -- checks -----------------------------------------------------------------------------------


def check_table(
    name: str, table: SatTable, kind: str, size: int, channels: int, order: int
) -> None:
    encoding = table.encoding
    if encoding == "wrap":
        ref = reference_of(kind, size, channels, order, encoding)
        assert table.data.dtype == ref.dtype and table.data.shape == ref.shape, (
            f"{name}: {table.data.dtype}{table.data.shape} vs reference {ref.dtype}{ref.shape}"
        )
        if not np.array_equal(table.data, ref):
            bad = np.argwhere(table.data != ref)
            raise AssertionError(
                f"{name} {kind} {size}^2 order {order} wrap: {len(bad)} of {ref.size} limbs differ "
                f"from the reference, first at {tuple(bad[0])}"
            )
        return
    t64, tol = float_bound(kind, size, channels, order)
    assert table.data.dtype == np.float32 and table.data.shape == t64.shape
    err = np.abs(table.data.astype(np.float64) - t64)
    worst = np.unravel_index(np.argmax(err - tol), err.shape)
    # Tolerance: gamma bound of the module docstring (every summation order obeys it).
    assert np.all(err <= tol), (
        f"{name} {kind} {size}^2 order {order} paper: |T - T64| = {err[worst]:.3e} exceeds the "
        f"bound {tol[worst]:.3e} at {worst} (max err {err.max():.3e}, max err/bound "
        f"{np.max(err / np.maximum(tol, 1e-300)):.3g})"
    )


def build(name: str, kind: str, size: int, channels: int, order: int, encoding: str) -> SatTable:
    backend = open_backend(name)
    img = image_of(kind, size, channels)
    return backend.build(img, plan_of(kind, size, channels, order, encoding))


def cases(names: list[str], sizes: tuple[int, ...], kinds: list[str]) -> list[Any]:
    """Parameters with the backend innermost, so each cached reference serves every backend."""
    out = []
    for size in sizes:
        for kind in kinds:
            for order in (1, 2, 3):
                for encoding in ("paper", "wrap"):
                    for name in names:
                        if name == "gl-rd" and encoding != "paper":
                            continue
                        marks = [pytest.mark.slow] if size >= 512 else []
                        out.append(
                            pytest.param(name, size, kind, order, encoding, marks=marks,
                                         id=f"{name}-{size}-{kind}-o{order}-{encoding}")
                        )  # fmt: skip
    return out


@pytest.mark.parametrize(
    ("name", "size", "kind", "order", "encoding"),
    cases(list(BACKENDS), (64, 512), list(INPUTS)),
)
def test_table_matches_reference(name: str, size: int, kind: str, order: int, encoding: str):
    """Each backend x input x order x encoding reproduces the reference (wrap exactly)."""
    table = build(name, kind, size, 3, order, encoding)
    check_table(name, table, kind, size, 3, order)


BIG = [
    pytest.param(
        name, kind, order, encoding, marks=pytest.mark.slow, id=f"{name}-{kind}-o{order}-{encoding}"
    )
    for kind, order, encoding in (("lognormal", 3, "wrap"), ("sun", 1, "paper"))
    for name in BACKENDS
    if name != "cpu-reference" and not (name == "gl-rd" and encoding == "wrap")
]


@pytest.mark.parametrize(("name", "kind", "order", "encoding"), BIG)
def test_table_2048_matches_reference(name: str, kind: str, order: int, encoding: str):
    """2048^2, one channel: multi-tile rows, long column carries, 128-bit carries (GL bands)."""
    table = build(name, kind, 2048, 1, order, encoding)
    check_table(name, table, kind, 2048, 1, order)


@pytest.mark.parametrize(
    ("name", "size", "kind", "order", "encoding"), cases(list(VARIANTS), (64, 100), ["lognormal"])
)
def test_geometry_variants_match_reference(
    name: str, size: int, kind: str, order: int, encoding: str
):
    """Chunked column scans, banded SSBO ranges and the work-group row scan on llvmpipe/PoCL."""
    table = build(name, kind, size, 3, order, encoding)
    check_table(name, table, kind, size, 3, order)


@pytest.mark.parametrize(
    ("size", "channels"), [(37, 3), (66, 3), (64, 1), (38, 2), (37, 4)], ids=lambda v: str(v)
)
@pytest.mark.parametrize("name", ["gl-scan", "gl-scan-banded-software"])
def test_gl_vector_packs_match_reference(name: str, size: int, channels: int):
    """GL software profile: SAT_PACK 1, 2 and 4 (as lanes = M * C allows), whole and banded."""
    backend = open_backend(name)
    if backend.profile == "software":
        from satbake import _kernels as kernels

        lanes = size * channels
        widest = 4 if lanes % 4 == 0 else 2 if lanes % 2 == 0 else 1
        for encoding, bits, most in (("paper", 0, 4), ("wrap", 64, 4), ("wrap", 128, 2)):
            pack = backend._pack(kernels.value_type(encoding, bits), lanes)
            assert pack == min(widest, most), (encoding, bits, lanes, pack)
    for encoding in ("paper", "wrap"):
        for order in (1, 2, 3):
            table = build(name, "lognormal", size, channels, order, encoding)
            check_table(name, table, "lognormal", size, channels, order)


@pytest.mark.parametrize("channels", [1, 2, 4])
@pytest.mark.parametrize("name", [n for n in BACKENDS if n != "gl-rd"])
def test_rint_ties_and_channel_counts(name: str, channels: int):
    """Quantisation rounds ties to even (like numpy's rint) and flushes subnormals to 0."""
    for order in (1, 3):
        table = build(name, "ties", 37, channels, order, "wrap")
        check_table(name, table, "ties", 37, channels, order)


@pytest.mark.parametrize("name", list(BACKENDS))
def test_paper_filters_within_error_bound(name: str):
    """Filtered values of a paper table obey SatTable.error_bound against the float64 filter."""
    size, width = 64, 5
    for kind in INPUTS:
        for order in (1, 2, 3):
            table = build(name, kind, size, 3, order, "paper")
            img = image_of(kind, size, 3)
            got = table.filter(width)
            want = direct_filter(img, order, width)
            bound = table.error_bound(width, img)
            inside = ~np.isnan(want)
            err = np.abs(got - want)[inside]
            # Tolerance: SatTable.error_bound (gamma_(2nM+1) on the table + float64 evaluation).
            assert np.all(err <= bound[inside]), (
                f"{name} {kind} order {order}: filter error {err.max():.3e} exceeds the bound "
                f"(worst err/bound {np.max(err / bound[inside]):.3g})"
            )


# -- protocol, options and device reporting ----------------------------------------------------


@pytest.mark.parametrize("name", list(BACKENDS))
def test_protocol_and_device_string(name: str):
    backend = open_backend(name)
    assert isinstance(backend, backends.Backend)
    assert backend.device() and len(backend.device()) > 10
    assert "paper" in backend.encodings()
    if name != "gl-rd":
        assert "wrap" in backend.encodings()


@pytest.mark.parametrize("name", ["gl-scan", "gl-rd", "cl"])
def test_unsupported_encodings_raise(name: str):
    """float64 is CPU-only and rd builds only paper: asking otherwise is a settings error."""
    backend = open_backend(name)
    img = image_of("lognormal", 64, 3)
    for encoding in ("float64", "paper", "wrap"):
        if encoding in backend.encodings():
            continue
        with pytest.raises(SettingsError):
            backend.build(img, plan_encoding(img, 1, encoding))


def test_gl_without_int64_refuses_wrap(monkeypatch):
    """A driver without GL_ARB_gpu_shader_int64 still builds paper, and says why not wrap."""
    backend = open_backend("gl-scan")
    monkeypatch.setattr(backend, "int64", False)
    img = image_of("lognormal", 64, 3)
    assert backend.encodings() == ("paper",)
    with pytest.raises(BackendUnavailable, match="GL_ARB_gpu_shader_int64"):
        backend.build(img, plan_encoding(img, 1, "wrap"))


def test_registry_creates_with_no_arguments_and_honours_env(monkeypatch):
    for name in ("gl", "cl", "cpu"):
        open_backend({"gl": "gl-scan", "cl": "cl", "cpu": "cpu-fast"}[name])  # fail if missing
    monkeypatch.setenv("SATBAKE_GL_ALGORITHM", "rd")
    monkeypatch.setenv("SATBAKE_CPU_IMPL", "reference")
    gl, cpu = backends.create("gl"), backends.create("cpu")
    try:
        assert gl.encodings() == ("paper",) and "rd" in gl.device()
        assert "reference" in cpu.device()
    finally:
        gl.close()
        cpu.close()
    monkeypatch.setenv("SATBAKE_GL_ALGORITHM", "bogus")
    with pytest.raises(SettingsError):
        backends.create("gl")


def test_auto_prefers_a_gpu_and_skips_software_devices(monkeypatch):
    """auto: gl, then cl, on a GPU only; llvmpipe GL and PoCL CPU devices (what CI has) are
    opened, seen to be software, closed, and skipped; no GPU device node: neither is probed."""
    for name in ("gl-scan", "cl"):
        open_backend(name)  # both start here (fail if missing), on CPU drivers
    monkeypatch.delenv("SATBAKE_BACKEND", raising=False)
    opened: list[str] = []
    real_create = backends.create

    def create(name: str):
        opened.append(name)
        return real_create(name)

    monkeypatch.setattr(backends, "create", create)
    monkeypatch.setattr(backends, "gpu_device_nodes", lambda: True)
    backend = backends.resolve("auto")
    backend.close()
    assert backend.name == "cpu" and opened == ["gl", "cl", "cpu"]
    opened.clear()
    monkeypatch.setattr(backends, "gpu_device_nodes", lambda: False)
    backends.resolve("auto").close()
    assert opened == ["cpu"]
    backends.resolve("gl").close()  # an explicit name still opens the software device
    assert opened == ["cpu", "gl"]


def test_status_reports_every_device():
    for name in ("gl-scan", "cl", "cpu-fast"):
        open_backend(name)
    rows = {row.name: row for row in backends.status()}
    assert set(rows) >= {"gl", "cl", "cpu"}
    for row in rows.values():
        assert row.available, f"{row.name}: {row.reason}"
        assert row.device
    assert "|" in rows["gl"].device and "driver" in rows["cl"].device


def test_cl_device_selection(monkeypatch):
    open_backend("cl")
    import pyopencl as cl

    from satbake.sat.backends.cl import select_device

    first = cl.get_platforms()[0].get_devices()[0]
    assert select_device(cl, "0:0") == first
    assert select_device(cl, first.name[:6].lower()) is not None
    with pytest.raises(BackendUnavailable):
        select_device(cl, "no such device anywhere")
    monkeypatch.setenv("SATBAKE_CL_DEVICE", "0:0")
    assert select_device(cl) == first


def test_cpu_fast_falls_back_to_reference_beyond_four_channels():
    backend = open_backend("cpu-fast")
    img = images.lognormal(np.random.default_rng(SEED), 16, 5)
    plan = plan_encoding(img, 2, "wrap")
    table = backend.build(img, plan)
    assert "reference" in table.device
    assert np.array_equal(table.data, reference_table(img, plan))


def test_gl_error_is_checked(monkeypatch):
    """A GL error after a dispatch surfaces as an exception instead of a silently wrong table."""
    backend = open_backend("gl-scan")
    img = image_of("lognormal", 64, 3)
    staged = backend.upload(img)
    try:
        monkeypatch.setattr(type(backend.ctx), "error", property(lambda self: "GL_INVALID_VALUE"))
        with pytest.raises(RuntimeError, match="GL_INVALID_VALUE"):
            backend.build_on_device(staged, plan_encoding(img, 1, "paper"))
    finally:
        monkeypatch.undo()
        backend.release(staged)
    assert math.isfinite(backend.build(img, plan_encoding(img, 1, "paper")).data.sum())


@pytest.mark.parametrize("name", ["gl", "cl"])
def test_run_time_compilation_is_announced(name, caplog):
    """The GPU-API backends compile their kernels at run time (the drivers cache them): the
    first compilation of a backend says so on the ``satbake.compile`` logger, which the CLI
    shows on a terminal."""
    caplog.set_level(logging.INFO, logger="satbake.compile")
    backend = backends.create(name)  # a new one: the session's have compiled already
    try:
        face = np.random.default_rng(7).random((16, 16, 3), dtype=np.float32)
        backend.build(face, plan_encoding(face, 1, "wrap"))
    finally:
        backend.close()
    notices = [r.getMessage() for r in caplog.records if r.name == "satbake.compile"]
    assert notices and notices[0].startswith(f"{name}: compiling kernels for ")
