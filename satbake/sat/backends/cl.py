"""CL backend: summed-area tables with pyopencl (``cl/sat.cl``), on a GPU or a CPU (PoCL).

Encodings ``paper`` (float32) and ``wrap`` (ulong wrap-around; 128 bits as two ulong with
carry), the latter bit-identical to :func:`satbake.sat.tables.reference_table`; ``float64`` is
CPU-only.  The algorithm is the same reduce-then-scan as the GL ``scan`` path: rows, then
columns, repeated ``order`` times in place, with the image quantised on the device exactly as
:func:`~satbake.sat.tables.quantise` does.

Device: ``$SATBAKE_CL_DEVICE`` (``"P:D"`` platform and device indices, or a case-insensitive
substring of ``"<platform> <device>"``), else the first GPU, else the first CPU device.  Programs
are built with ``-I <cl dir>`` and never with ``-cl-fast-relaxed-math``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from satbake import _kernels as kernels
from satbake.errors import BackendUnavailable, SettingsError
from satbake.sat.backends.device import (
    StagedBuild,
    column_chunk_rows,
    compiling,
    option,
    square_face,
    wrap_inverse_steps,
)
from satbake.sat.backends.scan import GPU_SCAN, SOFTWARE_SCAN
from satbake.sat.tables import EncodingPlan

PROFILES = ("auto", "gpu", "cpu")


SCAN_SHAPES = {"gpu": GPU_SCAN, "cpu": SOFTWARE_SCAN}


@dataclass
class DeviceImage:
    """A face uploaded to the OpenCL context."""

    buffer: Any
    shape: tuple[int, int, int]


@dataclass
class DeviceTable:
    """A built table still on the device (release() keeps its storage for the next build)."""

    buffer: Any
    shape: tuple[int, ...]
    dtype: str
    nbytes: int = 0


def select_device(cl: Any, spec: str | None = None) -> Any:
    """The OpenCL device named by ``spec`` / ``$SATBAKE_CL_DEVICE``, else first GPU, else CPU."""
    spec = spec if spec is not None else os.environ.get("SATBAKE_CL_DEVICE", "")
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:
        raise BackendUnavailable(f"no OpenCL platform (ICD loader found none): {exc}") from exc
    found = [(p, d) for p in platforms for d in _devices(cl, p)]
    if not found:
        raise BackendUnavailable(f"no OpenCL device on {len(platforms)} platform(s)")
    if spec:
        if ":" in spec and all(part.isdigit() for part in spec.split(":", 1)):
            pi, di = (int(part) for part in spec.split(":", 1))
            try:
                return _devices(cl, platforms[pi])[di]
            except IndexError:
                raise BackendUnavailable(f"SATBAKE_CL_DEVICE={spec}: no such device") from None
        for p, d in found:
            if spec.lower() in f"{p.name} {d.name}".lower():
                return d
        names = "; ".join(f"{p.name} / {d.name}" for p, d in found)
        raise BackendUnavailable(f"SATBAKE_CL_DEVICE={spec!r} matches none of: {names}")
    for kind in (cl.device_type.GPU, cl.device_type.CPU):
        for _, d in found:
            if d.type & kind:
                return d
    return found[0][1]


def _devices(cl: Any, platform: Any) -> list[Any]:
    try:
        return list(platform.get_devices())
    except cl.Error:
        return []


class CLBackend(StagedBuild[DeviceImage, DeviceTable]):
    """Builds tables on one OpenCL device (first GPU, else PoCL on the CPU in CI).

    ``device``: a ``$SATBAKE_CL_DEVICE``-style selector.  ``profile``: scan geometry, ``"gpu"``
    (work-group row scan, chunked column scan) or ``"cpu"`` (serial rows and columns); ``"auto"``
    (default, or ``$SATBAKE_CL_PROFILE``) follows the device type.  ``chunk_rows``: rows per
    column chunk (default: all rows for ``cpu``, about ``2^18 / lanes`` chunks for ``gpu``).
    """

    name = "cl"

    def __init__(
        self,
        device: str | None = None,
        *,
        profile: str | None = None,
        chunk_rows: int | None = None,
    ) -> None:
        profile = option(profile, "SATBAKE_CL_PROFILE", PROFILES, "cl profile")
        import pyopencl as cl  # lazy: a GPU package, loaded only here (ImportError: absent)

        self._cl = cl
        self.dev = select_device(cl, device)
        try:
            self.ctx = cl.Context([self.dev])
            self.queue = cl.CommandQueue(self.ctx)
        except cl.Error as exc:
            raise BackendUnavailable(f"cannot open OpenCL device {self.dev.name}: {exc}") from exc
        is_gpu = bool(self.dev.type & cl.device_type.GPU)
        self.profile = profile if profile != "auto" else ("gpu" if is_gpu else "cpu")
        self.shape = SCAN_SHAPES[self.profile]
        self.chunk_rows = chunk_rows
        self.full_profile = self.dev.profile == "FULL_PROFILE"  # ulong is core there
        self._programs: dict[tuple[tuple[str, int], ...], Any] = {}
        self._pool: dict[int, list[Any]] = {}

    # -- Backend protocol ---------------------------------------------------------------------

    def device(self) -> str:
        p = self.dev.platform
        types = self._cl.device_type
        kind = (
            "GPU" if self.dev.type & types.GPU else "CPU" if self.dev.type & types.CPU else "other"
        )
        return (
            f"{p.name} ({p.version.strip()}) | {self.dev.name.strip()} [{kind}] | "
            f"driver {self.dev.driver_version} | {self.profile} profile"
        )

    def encodings(self) -> tuple[str, ...]:
        return ("paper", "wrap") if self.full_profile else ("paper",)

    def close(self) -> None:
        self.queue.finish()
        for free in self._pool.values():
            for buffer in free:
                buffer.release()
        self._pool.clear()
        self._programs.clear()

    # -- device-side steps (also used by bench/sat_throughput.py) -----------------------------

    def upload(self, image: np.ndarray) -> DeviceImage:
        """Copy a float32 ``[M, M, C]`` face (C <= 4) to the device."""
        img = square_face(image)
        mf = self._cl.mem_flags
        buffer = self._cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=img)
        self.queue.finish()
        return DeviceImage(buffer, img.shape)

    def build_on_device(self, staged: DeviceImage, plan: EncodingPlan) -> DeviceTable:
        """Build the table of an uploaded face; returns once the device has finished."""
        if plan.encoding not in self.encodings():
            raise SettingsError(
                f"cl backend cannot build {plan.encoding!r} tables; it builds "
                f"{', '.join(self.encodings())}"
            )
        cl = self._cl
        m, _, c = staged.shape
        vt = kernels.value_type(plan.encoding, plan.bits)
        lanes = m * c
        nbytes = lanes * m * vt.nbytes
        if nbytes > self.dev.max_mem_alloc_size:
            raise SettingsError(
                f"a {nbytes / 2**20:.0f} MiB table exceeds the device's max allocation "
                f"({self.dev.max_mem_alloc_size / 2**20:.0f} MiB)"
            )
        sh = self.shape
        prog = self._program(vt.code, c)
        params_f, params_q = self._params(plan, c)
        table = self._take(nbytes)
        chunk_rows = column_chunk_rows(m, lanes, self.chunk_rows, self.profile == "cpu")
        chunks = -(-m // chunk_rows)
        partial_bytes = chunks * lanes * vt.nbytes
        partial = self._take(partial_bytes)
        col_global = -(-lanes // (sh.col_threads * sh.col_lanes)) * sh.col_threads
        if sh.row_mode == 0:
            row_global = m * sh.row_threads
        else:
            row_global = -(-m // sh.row_threads) * sh.row_threads
        u32, q = np.uint32, self.queue
        rows_k, scan_k = cl.Kernel(prog, "sat_rows"), cl.Kernel(prog, "sat_cols_scan")
        reduce_k, carry_k = cl.Kernel(prog, "sat_cols_reduce"), cl.Kernel(prog, "sat_cols_carry")
        row_args = (staged.buffer, table, u32(m))
        col_args = (u32(lanes), u32(m), u32(chunk_rows))
        grid_rows, grid_cols = (
            ((row_global,), (sh.row_threads,)),
            ((col_global, chunks), (sh.col_threads, 1)),
        )
        for k in range(plan.order):
            rows_k(q, *grid_rows, *row_args, np.int32(k == 0), params_f, params_q)
            if chunks > 1:
                reduce_k(q, *grid_cols, table, partial, *col_args)
                carry_k(q, (col_global,), (sh.col_threads,), partial, u32(lanes), u32(chunks))
            scan_k(q, *grid_cols, table, partial, *col_args, u32(chunks))
        self.queue.finish()
        self._give(partial_bytes, partial)
        shape = (m, m, c) + ((vt.limbs,) if vt.limbs else ())
        return DeviceTable(table, shape, vt.view, nbytes)

    def download(self, table: DeviceTable) -> np.ndarray:
        """Read a built table back: float32 ``[M, M, C]`` or uint32 limbs ``[M, M, C, L]``."""
        out = np.empty(table.shape, dtype=table.dtype)
        self._cl.enqueue_copy(self.queue, out, table.buffer)
        self.queue.finish()
        return out

    def copy_on_device(self, staged: DeviceImage) -> float:
        """Buffer-to-buffer copy of the uploaded face (the bandwidth baseline); seconds taken."""
        nbytes = int(np.prod(staged.shape)) * 4
        dst = self._cl.Buffer(self.ctx, self._cl.mem_flags.READ_WRITE, nbytes)
        self._cl.enqueue_fill_buffer(self.queue, dst, np.zeros(1, dtype=np.uint8), 0, nbytes)
        self.queue.finish()
        start = time.perf_counter()
        self._cl.enqueue_copy(self.queue, dst, staged.buffer)
        self.queue.finish()
        elapsed = time.perf_counter() - start
        dst.release()
        return elapsed

    def release(self, obj: DeviceImage | DeviceTable) -> None:
        """Free an uploaded face; a table's storage is kept for the next build of its size."""
        if isinstance(obj, DeviceTable) and obj.nbytes:
            self._give(obj.nbytes, obj.buffer)
        else:
            obj.buffer.release()

    def _take(self, nbytes: int) -> Any:
        """Reuse pooled storage (builds of one size recur: no re-allocation, no first touch)."""
        free = self._pool.get(nbytes)
        if free:
            return free.pop()
        return self._cl.Buffer(self.ctx, self._cl.mem_flags.READ_WRITE, max(nbytes, 4))

    def _give(self, nbytes: int, buffer: Any) -> None:
        free = self._pool.setdefault(nbytes, [])
        if len(free) < 2:
            free.append(buffer)
        else:
            buffer.release()

    # -- plumbing -----------------------------------------------------------------------------

    def _params(self, plan: EncodingPlan, channels: int) -> tuple[Any, Any]:
        params_f = np.zeros(8, dtype=np.float32)
        params_q = np.zeros(4, dtype=np.int64)
        if plan.encoding == "paper":
            params_f[:channels] = plan.offset.astype(np.float32)
        else:
            assert plan.offset_q is not None
            params_f[4 : 4 + channels] = wrap_inverse_steps(plan).astype(np.float32)
            params_q[:channels] = plan.offset_q
        mf = self._cl.mem_flags
        flags = mf.READ_ONLY | mf.COPY_HOST_PTR
        return (
            self._cl.Buffer(self.ctx, flags, hostbuf=params_f),
            self._cl.Buffer(self.ctx, flags, hostbuf=params_q),
        )

    def _program(self, sat_type: int, channels: int) -> Any:
        sh = self.shape
        defines = {
            "SAT_TYPE": sat_type,
            "CHANNELS": channels,
            "ROW_MODE": sh.row_mode,
            "ROW_THREADS": sh.row_threads,
            "ROW_ITEMS": sh.row_items,
            "COL_THREADS": sh.col_threads,
            "COL_LANES": sh.col_lanes,
        }
        key = tuple(sorted(defines.items()))
        if key not in self._programs:
            src = kernels.source("cl", "sat.cl", defines)
            try:
                with compiling(self, f"sat.cl ({channels} channels, type {sat_type})"):
                    program = self._cl.Program(self.ctx, src).build(
                        options=["-I", str(kernels.root("cl"))]
                    )
            except self._cl.Error as exc:
                raise BackendUnavailable(
                    f"OpenCL could not build sat.cl ({defines}): {exc}"
                ) from exc
            self._programs[key] = program
        return self._programs[key]
