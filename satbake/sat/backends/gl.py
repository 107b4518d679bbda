"""GL backend: summed-area tables on OpenGL 4.3+ through a headless moderngl (EGL) context.

Two algorithms (``GLBackend(algorithm=...)`` or ``$SATBAKE_GL_ALGORITHM``; default ``scan``):

``scan``  work-efficient compute-shader scan (``gl/sat_rows.comp``, ``gl/sat_cols.comp``): rows
          then columns, repeated ``order`` times, in place in one SSBO.  Encodings ``paper``
          (float32) and ``wrap`` (uint64 via ``GL_ARB_gpu_shader_int64``; 128 bits as two uint64
          with carry), the latter bit-identical to :func:`satbake.sat.tables.reference_table`.  The
          float32 image is uploaded and quantised on the GPU exactly as :func:`~satbake.sat.tables.
          quantise` does (see ``gl/include/sat_value.glsl``).  The ``software`` profile moves
          values in packs of up to 4 per SSBO access (``gl/include/sat_pack.glsl``).
``rd``    the paper's recursive doubling (Hensley et al. 2005) in fragment-shader passes over
          ping-pong RGBA32F textures (``gl/sat_rd.frag``): ``paper`` only, the faithful baseline.

``float64`` tables are CPU-only.  SSBO ranges are limited (``GL_MAX_SHADER_STORAGE_BLOCK_SIZE``,
128 MiB on llvmpipe), so large tables are processed in bands of rows bound as separate ranges;
column carries pass from band to band.  ``ctx.error`` is checked after every dispatch.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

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

ALGORITHMS = ("scan", "rd")
PROFILES = ("auto", "gpu", "software")
COPY_THREADS, COPY_ITEMS = 256, 4
SSBO_ALIGN = 256  # the largest GL_SHADER_STORAGE_BUFFER_OFFSET_ALIGNMENT the spec allows
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "lavapipe")


F = TypeVar("F", bound=Callable[..., Any])


def _current(method: F) -> F:
    """Run a GLBackend method with its context current (several may be open in one process)."""

    @functools.wraps(method)
    def wrapper(self: GLBackend, *args: Any, **kwargs: Any) -> Any:
        with self.ctx:
            return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


SCAN_SHAPES = {"gpu": GPU_SCAN, "software": SOFTWARE_SCAN}
# Software profile: the most values per SSBO access (SAT_PACK, gl/include/sat_pack.glsl) by
# SAT_TYPE; the largest that divides lanes = M * C is used (GPUs: 1).  llvmpipe loops over the
# SIMD lanes at every SSBO access of a non-uniform address, so a vec4 access costs about what a
# scalar one does.  The kernels' lanes are then packs: ScanShape.col_lanes packs per column
# invocation (16: NIR unrolls that loop; left rolled, as at 64, its iterations count against
# gallivm's 65535 per shader for all loops together, reached at row 992: wrong tables, no error).
SOFTWARE_PACKS = {0: 4, 1: 4, 2: 2}


@dataclass
class DeviceImage:
    """A face uploaded to the GL context (SSBO for ``scan``, RGBA32F texture for ``rd``)."""

    obj: Any
    shape: tuple[int, int, int]


@dataclass
class DeviceTable:
    """A built table still on the GL context (``pool_key``: where release() recycles it)."""

    obj: Any
    shape: tuple[int, ...]
    dtype: str
    channels: int
    pool_key: tuple[Any, ...] = ()
    extra: Any = None  # rd: the framebuffer of the result texture


@dataclass(frozen=True)
class _Band:
    row0: int
    rows: int


class GLBackend(StagedBuild[DeviceImage, DeviceTable]):
    """Builds tables on a standalone EGL context (Mesa llvmpipe in CI, any GL 4.3+ GPU).

    ``algorithm``: ``"scan"`` or ``"rd"`` (default ``$SATBAKE_GL_ALGORITHM`` or ``"scan"``).
    ``profile``: scan geometry, ``"gpu"`` (work-group row scan, chunked column scan) or
    ``"software"`` (serial rows and columns, for CPU rasterisers); ``"auto"`` (default, or
    ``$SATBAKE_GL_PROFILE``) picks ``software`` on llvmpipe/softpipe, else ``gpu``.
    ``chunk_rows``: rows per column-scan chunk (default: the whole band for ``software``, which
    makes the column scan one 1R1W pass; about ``2^18 / lanes`` chunks for ``gpu``).
    ``max_band_bytes``: cap on one bound SSBO range (default: the driver's block-size limit).
    """

    name = "gl"

    def __init__(
        self,
        algorithm: str | None = None,
        *,
        profile: str | None = None,
        chunk_rows: int | None = None,
        max_band_bytes: int | None = None,
    ) -> None:
        algorithm = option(algorithm, "SATBAKE_GL_ALGORITHM", ALGORITHMS, "gl algorithm")
        profile = option(profile, "SATBAKE_GL_PROFILE", PROFILES, "gl profile")
        import moderngl  # lazy: a GPU package, loaded only here (ImportError: absent)

        self._mgl = moderngl
        try:
            options: dict[str, Any] = {"standalone": True, "backend": "egl", "require": 430}
            self.ctx = moderngl.create_context(**options)
        except Exception as exc:
            raise BackendUnavailable(f"no OpenGL 4.3 EGL context: {exc}") from exc
        self.algorithm = algorithm
        self.info = dict(self.ctx.info)
        self.renderer = str(self.info.get("GL_RENDERER", "?"))
        self.int64 = "GL_ARB_gpu_shader_int64" in self.ctx.extensions
        software = any(s in self.renderer.lower() for s in SOFTWARE_RENDERERS)
        self.profile = profile if profile != "auto" else ("software" if software else "gpu")
        self.shape = SCAN_SHAPES[self.profile]
        block = int(self.info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 1 << 27))
        self.max_band_bytes = min(block, max_band_bytes or block)
        self.chunk_rows = chunk_rows
        self._programs: dict[tuple[Any, ...], Any] = {}
        self._vaos: dict[int, Any] = {}  # rd: one empty vertex array per program
        self._parking: Any = None
        self._parking_tex: Any = None
        self._pool: dict[tuple[Any, ...], list[Any]] = {}

    # -- Backend protocol ---------------------------------------------------------------------

    def device(self) -> str:
        int64 = "int64" if self.int64 else "no GL_ARB_gpu_shader_int64"
        return (
            f"{self.renderer} | {self.info.get('GL_VERSION', '?')} | "
            f"{self.info.get('GL_VENDOR', '?')} | {int64} | {self.algorithm}"
            + (f" ({self.profile})" if self.algorithm == "scan" else "")
        )

    def encodings(self) -> tuple[str, ...]:
        if self.algorithm == "rd" or not self.int64:
            return ("paper",)
        return ("paper", "wrap")

    def close(self) -> None:
        with self.ctx:
            for program in self._programs.values():
                program.release()
            self._programs.clear()
            self._park_framebuffer()
            for items in self._pool.values():
                for item in items:
                    for obj in item if isinstance(item, tuple) else (item,):
                        obj.release()
            self._pool.clear()
            for obj in (*self._vaos.values(), self._parking, self._parking_tex):
                if obj is not None:
                    obj.release()
        self.ctx.release()

    # -- device-side steps (also used by bench/sat_throughput.py) -----------------------------

    @_current
    def upload(self, image: np.ndarray) -> DeviceImage:
        """Copy a float32 ``[M, M, C]`` face (C <= 4) to the context."""
        img = square_face(image)
        m, _, c = img.shape
        if self.algorithm == "rd":
            limit = int(self.info.get("GL_MAX_TEXTURE_SIZE", 0))
            if m > limit:
                raise SettingsError(f"{m}-texel face exceeds GL_MAX_TEXTURE_SIZE {limit}")
            rgba = np.zeros((m, m, 4), dtype=np.float32)
            rgba[..., :c] = img
            texture = self.ctx.texture((m, m), 4, rgba, dtype="f4")
            texture.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
            return DeviceImage(texture, img.shape)
        return DeviceImage(self.ctx.buffer(img), img.shape)

    @_current
    def build_on_device(self, staged: DeviceImage, plan: EncodingPlan) -> DeviceTable:
        """Build the table of an uploaded face; returns once the GPU has finished."""
        if plan.encoding not in self.encodings():
            if plan.encoding == "wrap" and self.algorithm == "scan":
                raise BackendUnavailable(
                    f"gl cannot build wrap tables on {self.renderer}: the driver lacks "
                    "GL_ARB_gpu_shader_int64"
                )
            raise SettingsError(
                f"gl backend ({self.algorithm}) cannot build {plan.encoding!r} tables; it builds "
                f"{', '.join(self.encodings())}"
            )
        table = self._rd(staged, plan) if self.algorithm == "rd" else self._scan(staged, plan)
        try:
            self.ctx.finish()
            self._check("build")
        except Exception:
            self.release(table)
            raise
        return table

    @_current
    def download(self, table: DeviceTable) -> np.ndarray:
        """Read a built table back: float32 ``[M, M, C]`` or uint32 limbs ``[M, M, C, L]``."""
        if self.algorithm == "rd":
            m = table.shape[0]
            rgba = np.empty((m, m, 4), dtype=np.float32)
            table.obj.read_into(rgba)
            return np.ascontiguousarray(rgba[..., : table.channels])
        out = np.empty(table.shape, dtype=table.dtype)
        table.obj.read_into(out)
        return out

    @_current
    def copy_on_device(self, staged: DeviceImage, method: str = "buffer") -> float:
        """Copy the uploaded face into a new buffer (the bandwidth baseline); seconds taken.

        ``method``: ``"buffer"`` (glCopyBufferSubData) or ``"shader"`` (gl/copy.comp).
        """
        nbytes = int(np.prod(staged.shape)) * 4
        src = staged.obj if self.algorithm != "rd" else self.ctx.buffer(reserve=nbytes)
        dst = self.ctx.buffer(reserve=nbytes)
        self.ctx.finish()
        start = time.perf_counter()
        if method == "buffer":
            self.ctx.copy_buffer(dst, src)
        else:
            self._copy_shader(src, dst, nbytes)
        self.ctx.finish()
        elapsed = time.perf_counter() - start
        self._check(f"copy ({method})")
        dst.release()
        if src is not staged.obj:
            src.release()
        return elapsed

    @_current
    def release(self, obj: DeviceImage | DeviceTable) -> None:
        """Free an uploaded face; a table's storage is kept for the next build of its size."""
        if isinstance(obj, DeviceTable) and obj.pool_key:
            self._give(obj.pool_key, (obj.obj, obj.extra) if obj.extra else obj.obj)
        else:
            obj.obj.release()

    def _take(self, key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        """Reuse pooled storage (builds of one size recur: no re-allocation, no first touch)."""
        free = self._pool.get(key)
        return free.pop() if free else make()

    def _give(self, key: tuple[Any, ...], item: Any) -> None:
        free = self._pool.setdefault(key, [])
        if len(free) < 2:
            free.append(item)
        else:
            for obj in item if isinstance(item, tuple) else (item,):
                obj.release()

    # -- scan ---------------------------------------------------------------------------------

    def _scan(self, staged: DeviceImage, plan: EncodingPlan) -> DeviceTable:
        m, _, c = staged.shape
        vt = kernels.value_type(plan.encoding, plan.bits)
        lanes = m * c
        row_bytes = lanes * vt.nbytes
        band_rows = (self.max_band_bytes - SSBO_ALIGN) // row_bytes
        if band_rows < 1:
            raise SettingsError(f"one table row ({row_bytes} bytes) exceeds the SSBO range limit")
        bands = [_Band(r, min(band_rows, m - r)) for r in range(0, m, band_rows)]
        rows = band_rows if len(bands) > 1 else m
        chunk_rows = column_chunk_rows(rows, lanes, self.chunk_rows, self.profile == "software")
        chunks = -(-min(band_rows, m) // chunk_rows)

        def buffer(nbytes: int) -> tuple[tuple[Any, ...], Any]:
            key = ("buffer", nbytes)
            return key, self._take(key, lambda: self.ctx.buffer(reserve=nbytes))

        table_key, table = buffer(row_bytes * m)
        scratch = [buffer(lanes * vt.nbytes) for _ in range(2)]
        if chunks > 1:
            scratch.append(buffer(chunks * lanes * vt.nbytes))
        carries = [scratch[0][1], scratch[1][1]]
        partial = scratch[2][1] if chunks > 1 else None
        pack = self._pack(vt, lanes)
        base = {"SAT_TYPE": vt.code, "CHANNELS": c, "SAT_PACK": pack}
        sh = self.shape
        try:
            for k in range(plan.order):
                from_image = k == 0
                rows = self._program(
                    "sat_rows.comp",
                    base,
                    ROW_MODE=sh.row_mode,
                    ROW_THREADS=sh.row_threads,
                    ROW_ITEMS=sh.row_items,
                    ROW_GROUP=math.lcm(c, pack),
                    **({"SAT_FROM_IMAGE": 1} if from_image else {}),
                )
                if from_image:
                    _set_encoding_uniforms(rows, plan)
                _set(rows, "u_size", m)
                for band in bands:
                    if from_image:
                        image_base = self._bind(staged.obj, 0, band, lanes * 4, 4 * pack)
                        _set(rows, "u_image_base", image_base)
                    table_base = self._bind(table, 1, band, row_bytes, vt.nbytes * pack)
                    _set(rows, "u_table_base", table_base)
                    _set(rows, "u_rows", band.rows)
                    groups = band.rows if sh.row_mode == 0 else -(-band.rows // sh.row_threads)
                    self._run(rows, groups)
                carries[0].clear()
                for index, band in enumerate(bands):
                    carry_in, carry_out = carries[index % 2], carries[1 - index % 2]
                    self._columns(
                        table, band, vt, lanes, pack, chunk_rows, partial, base, carry_in, carry_out
                    )
        finally:
            for key, buf in scratch:
                self._give(key, buf)
        shape = (m, m, c) + ((vt.limbs,) if vt.limbs else ())
        return DeviceTable(table, shape, vt.view, c, table_key)

    def _columns(
        self,
        table: Any,
        band: _Band,
        vt: kernels.ValueType,
        lanes: int,
        pack: int,
        chunk_rows: int,
        partial: Any,
        base: dict[str, int],
        carry_in: Any,
        carry_out: Any,
    ) -> None:
        """Column passes of one band; a lane of the kernel is one pack of ``pack`` values."""
        row_bytes = lanes * vt.nbytes
        packs = lanes // pack
        elem_bytes = vt.nbytes * pack
        chunks = -(-band.rows // chunk_rows)
        sh = self.shape
        groups = -(-packs // (sh.col_threads * sh.col_lanes))
        base = {**base, "COL_THREADS": sh.col_threads, "COL_LANES": sh.col_lanes}
        uniforms = {"u_lanes": packs, "u_rows": band.rows, "u_chunk_rows": chunk_rows}
        uniforms["u_chunks"] = chunks
        if chunks > 1:
            reduce = self._program("sat_cols.comp", base, COLS_PASS=1)
            _set_all(reduce, uniforms)
            _set(reduce, "u_table_base", self._bind(table, 1, band, row_bytes, elem_bytes))
            partial.bind_to_storage_buffer(2)
            self._run(reduce, groups, chunks)
            carry = self._program("sat_cols.comp", base, COLS_PASS=2)
            _set_all(carry, uniforms)
            partial.bind_to_storage_buffer(2)
            carry_in.bind_to_storage_buffer(3)
            self._run(carry, groups)
        scan = self._program("sat_cols.comp", base, COLS_PASS=3)
        _set_all(scan, uniforms)
        _set(scan, "u_table_base", self._bind(table, 1, band, row_bytes, elem_bytes))
        (partial if chunks > 1 else carry_in).bind_to_storage_buffer(2)
        carry_out.bind_to_storage_buffer(4)
        self._run(scan, groups, chunks)

    def _pack(self, vt: kernels.ValueType, lanes: int) -> int:
        """Values per SSBO access: 1 on GPUs; else the largest allowed one dividing ``lanes``."""
        if self.profile == "gpu":
            return 1
        top = SOFTWARE_PACKS[vt.code]
        return next(p for p in (4, 2, 1) if p <= top and lanes % p == 0)

    @staticmethod
    def _bind(buffer: Any, binding: int, band: _Band, row_bytes: int, elem_bytes: int) -> int:
        """Bind the band's rows of ``buffer``; returns the element offset inside the range.

        Ranges must start at a multiple of the offset alignment, so the range starts at the
        aligned byte below the band and the shader skips ``(start - aligned) / elem_bytes``.
        """
        start = band.row0 * row_bytes
        aligned = start // SSBO_ALIGN * SSBO_ALIGN
        size = start - aligned + band.rows * row_bytes
        buffer.bind_to_storage_buffer(binding, offset=aligned, size=size)
        return (start - aligned) // elem_bytes

    # -- recursive doubling -------------------------------------------------------------------

    def _rd(self, staged: DeviceImage, plan: EncodingPlan) -> DeviceTable:
        mgl = self._mgl
        m, _, c = staged.shape
        key = ("rd", m)

        def make_target() -> tuple[Any, Any]:
            tex = self.ctx.texture((m, m), 4, dtype="f4")
            tex.filter = (mgl.NEAREST, mgl.NEAREST)
            return tex, self.ctx.framebuffer(color_attachments=[tex])

        pairs = [self._take(key, make_target) for _ in range(2)]
        textures = [p[0] for p in pairs]
        fbos = [p[1] for p in pairs]
        offset_prog = self._program(("sat_rd.vert", "sat_rd.frag"), {"RD_OFFSET": 1})
        double_prog = self._program(("sat_rd.vert", "sat_rd.frag"), {"RD_OFFSET": 0})
        offset = np.zeros(4, dtype=np.float32)
        offset[:c] = plan.offset.astype(np.float32)
        _set(offset_prog, "u_step", (0, 0))
        offset_prog["u_offset"].write(offset.tobytes())
        self.ctx.disable(mgl.BLEND | mgl.DEPTH_TEST | mgl.CULL_FACE)
        steps = [1 << i for i in range(max(1, math.ceil(math.log2(m))))] if m > 1 else []
        src: Any = staged.obj
        target = 0
        try:
            self._draw(offset_prog, src, fbos[target], m)
            src = textures[target]
            for _ in range(plan.order):
                for axis in (0, 1):
                    for step in steps:
                        target = 1 - target
                        _set(double_prog, "u_step", (step, 0) if axis == 0 else (0, step))
                        self._draw(double_prog, src, fbos[target], m)
                        src = textures[target]
        finally:
            self._park_framebuffer()
            self._give(key, pairs[1 - target])
        return DeviceTable(textures[target], (m, m, c), "float32", c, key, fbos[target])

    def _park_framebuffer(self) -> None:
        """Bind a long-lived 1x1 framebuffer, so that releasing ours never leaves a dead binding.

        (moderngl re-binds the previous framebuffer after creating one; a released one there
        makes the next creation fail with GL_INVALID_OPERATION.)
        """
        if self._parking is None:
            self._parking_tex = self.ctx.texture((1, 1), 4, dtype="f4")
            self._parking = self.ctx.framebuffer(color_attachments=[self._parking_tex])
        self._parking.use()

    def _draw(self, program: Any, source: Any, fbo: Any, m: int) -> None:
        fbo.use()
        fbo.viewport = (0, 0, m, m)
        source.use(0)
        _set(program, "u_source", 0)
        if program.glo not in self._vaos:
            self._vaos[program.glo] = self.ctx.vertex_array(program, [])
        self._vaos[program.glo].render(self._mgl.TRIANGLES, vertices=3)
        self._check("recursive-doubling pass")

    # -- plumbing -----------------------------------------------------------------------------

    def _copy_shader(self, src: Any, dst: Any, nbytes: int) -> None:
        words = nbytes // 4
        limit = self.max_band_bytes - SSBO_ALIGN
        prog = self._program("copy.comp", {}, COPY_THREADS=COPY_THREADS, COPY_ITEMS=COPY_ITEMS)
        for start in range(0, words, limit // 4):
            count = min(limit // 4, words - start)
            src.bind_to_storage_buffer(0, offset=start * 4, size=count * 4)
            dst.bind_to_storage_buffer(1, offset=start * 4, size=count * 4)
            _set_all(prog, {"u_words": count, "u_src_base": 0, "u_dst_base": 0})
            self._run(prog, -(-count // (COPY_THREADS * COPY_ITEMS)))

    def _program(self, name: str | tuple[str, str], base: dict[str, int], **defines: int) -> Any:
        merged = {**base, **defines}
        key = (name, tuple(sorted(merged.items())))
        if key not in self._programs:
            prog: Any
            try:
                with compiling(self, str(name)):
                    if isinstance(name, tuple):
                        vert, frag = (kernels.source("gl", n, merged) for n in name)
                        prog = self.ctx.program(vertex_shader=vert, fragment_shader=frag)
                    else:
                        prog = self.ctx.compute_shader(kernels.source("gl", name, merged))
            except Exception as exc:
                raise BackendUnavailable(
                    f"GL could not compile {name} with {merged}: {exc}"
                ) from exc
            self._programs[key] = prog
        return self._programs[key]

    def _run(self, program: Any, gx: int, gy: int = 1) -> None:
        program.run(gx, gy, 1)
        self.ctx.memory_barrier(self._mgl.SHADER_STORAGE_BARRIER_BIT)
        self._check("compute dispatch")

    def _check(self, what: str) -> None:
        error = self.ctx.error
        if error != "GL_NO_ERROR":
            raise RuntimeError(f"OpenGL error after {what}: {error}")


def _set(program: Any, name: str, value: Any) -> None:
    """Set a uniform if the compiler kept it (unused uniforms are optimised away)."""
    try:
        uniform = program[name]
    except KeyError:
        return
    uniform.value = value


def _set_all(program: Any, values: dict[str, Any]) -> None:
    for name, value in values.items():
        _set(program, name, value)


def _write_array(program: Any, name: str, values: np.ndarray) -> None:
    """Write the leading elements of a uniform array (the compiler may shorten it)."""
    try:
        uniform = program[name]
    except KeyError:
        return
    count = max(1, uniform.array_length)
    uniform.write(np.ascontiguousarray(values[:count]).tobytes())


def _set_encoding_uniforms(program: Any, plan: EncodingPlan) -> None:
    channels = len(plan.offset)
    offset = np.zeros(4, dtype=np.float32)
    inv_step = np.ones(4, dtype=np.float32)
    offset_q = np.zeros((4, 2), dtype=np.int32)
    if plan.encoding == "paper":
        offset[:channels] = plan.offset.astype(np.float32)
    else:
        assert plan.offset_q is not None
        inv_step[:channels] = wrap_inverse_steps(plan).astype(np.float32)
        offset_q[:channels] = plan.offset_q.astype(np.int64).view(np.int32).reshape(-1, 2)
    _write_array(program, "u_offset", offset)
    _write_array(program, "u_inv_step", inv_step)
    _write_array(program, "u_offset_q", offset_q)
