"""GL helpers of the render tests: an EGL context, the bake's textures uploaded as the shader
binds them (docs/runtime-shader.md, "Textures"), harness programs and read-back.

Textures come from the bake's own files, read by independent readers: the SAT and irradiance
EXRs by the OpenEXR bindings (``satbake.formats.exr.read_exr_parts``), the cube chain from its KTX2
file (whose bytes ``tests/pipeline/test_engine_stage.py`` checks with ktx-parse).  moderngl cannot
upload cube-map mip levels, so those go through ``glTexImage2D`` of the GLVND dispatch library
(libOpenGL.so.0) on the current context.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import Any

import numpy as np

from satbake.formats.exr import read_exr_parts
from satbake.manifest import read_manifest
from tests.helpers import runtime_eval as runtime
from tests.helpers.paths import ROOT

GL_HARNESS = ROOT / "tests" / "gl"  # the harness shaders

GL_TEXTURE_CUBE_MAP = 0x8513
GL_TEXTURE_CUBE_MAP_POSITIVE_X = 0x8515
GL_TEXTURE_CUBE_MAP_SEAMLESS = 0x884F
GL_TEXTURE_MIN_FILTER, GL_TEXTURE_MAG_FILTER = 0x2801, 0x2800
GL_TEXTURE_BASE_LEVEL, GL_TEXTURE_MAX_LEVEL = 0x813C, 0x813D
GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE = 0x2802, 0x2803, 0x812F
GL_LINEAR, GL_LINEAR_MIPMAP_LINEAR = 0x2601, 0x2703
GL_RGBA, GL_FLOAT = 0x1908, 0x1406
GL_RGBA16F, GL_RGBA32F = 0x881A, 0x8814


@functools.cache
def context() -> Any:
    """One headless OpenGL 4.5 context (Mesa llvmpipe over EGL in CI).  Fails, never skips."""
    import moderngl

    ctx = moderngl.create_context(standalone=True, backend="egl", require=450)
    return ctx


@functools.cache
def _libgl() -> Any:
    """GL entry points dispatched to the current context (GLVND: libOpenGL, else libGL)."""
    try:
        lib = ctypes.CDLL("libOpenGL.so.0")
    except OSError:
        lib = ctypes.CDLL("libGL.so.1")
    lib.glTexImage2D.argtypes = [
        ctypes.c_uint,
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_uint,
        ctypes.c_uint,
        ctypes.c_void_p,
    ]
    return lib


INCLUDE = '#include "satbake_ibl.glsl"'


def source(folder: Path, harness: str) -> str:
    """A harness from tests/gl with its include line replaced by the bake's satbake_ibl.glsl."""
    lines = (GL_HARNESS / harness).read_text().splitlines()
    (at,) = [i for i, line in enumerate(lines) if line.startswith(INCLUDE)]
    lines[at] = (folder / "satbake_ibl.glsl").read_text()
    return "\n".join(lines) + "\n"


def program(folder: Path, harness: str = "harness.frag") -> Any:
    ctx = context()
    vertex = (GL_HARNESS / "fullscreen.vert").read_text()
    return ctx.program(vertex_shader=vertex, fragment_shader=source(folder, harness))


def upload_cube(levels: list[np.ndarray], half: bool) -> Any:
    """A GL cube map with every mip of ``levels`` (``[6, S_k, S_k, 4]`` float32), trilinear,
    seamless: what an engine loading the KTX2 file makes."""
    ctx = context()
    size = levels[0].shape[1]
    tex = ctx.texture_cube((size, size), 4, dtype="f2" if half else "f4")
    gl = _libgl()
    gl.glBindTexture(GL_TEXTURE_CUBE_MAP, tex.glo)
    internal = GL_RGBA16F if half else GL_RGBA32F
    for k, level in enumerate(levels):
        s = level.shape[1]
        for face in range(6):
            data = np.ascontiguousarray(level[face], dtype=np.float32)
            gl.glTexImage2D(
                GL_TEXTURE_CUBE_MAP_POSITIVE_X + face,
                k,
                internal,
                s,
                s,
                0,
                GL_RGBA,
                GL_FLOAT,
                data.ctypes.data,
            )
    gl.glTexParameteri(GL_TEXTURE_CUBE_MAP, GL_TEXTURE_BASE_LEVEL, 0)
    gl.glTexParameteri(GL_TEXTURE_CUBE_MAP, GL_TEXTURE_MAX_LEVEL, len(levels) - 1)
    gl.glTexParameteri(GL_TEXTURE_CUBE_MAP, GL_TEXTURE_MIN_FILTER, GL_LINEAR_MIPMAP_LINEAR)
    gl.glTexParameteri(GL_TEXTURE_CUBE_MAP, GL_TEXTURE_MAG_FILTER, GL_LINEAR)
    gl.glEnable(GL_TEXTURE_CUBE_MAP_SEAMLESS)
    error = ctx.error
    assert error == "GL_NO_ERROR", error
    return tex


def chain_levels(folder: Path) -> tuple[list[np.ndarray], bool]:
    """The cube chain's mips from its KTX2 file ([6, S_k, S_k, 4] float32) and whether half."""
    from satbake.formats.ktx2 import read_ktx2

    manifest = read_manifest(folder)
    (entry,) = [
        e
        for e in manifest["files"]
        if e["role"] == "cubemap" and e["content"] == "chain" and e["format"] == "ktx2"
    ]
    ktx = read_ktx2(folder / entry["path"])
    return ktx.levels, entry["pixel_type"] == "half"


def upload(folder: Path) -> list[Any]:
    """Every texture of the bake at the shader's bindings (kept alive by the returned list)."""
    import moderngl

    ctx = context()
    manifest = read_manifest(folder)
    spec = runtime.runtime_spec(manifest)
    keep: list[Any] = []
    parts_cache: dict[str, Any] = {}

    def parts(path: str) -> Any:
        if path not in parts_cache:
            parts_cache[path] = read_exr_parts(folder / path)
        return parts_cache[path]

    for order, info in spec.tables.items():
        data = parts(info.path)
        layers = runtime.sat_layers(data["front"][0], data["back"][0])
        m = spec.texels
        if layers.dtype == np.uint32:
            tex = ctx.texture_array((m, m, 6), layers.shape[-1], layers.tobytes(), dtype="u4")
        else:
            tex = ctx.texture_array((m, m, 6), 1, layers.tobytes(), dtype="f4")
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        tex.use(location=order - 1)
        keep.append(tex)
    if spec.irradiance is not None:
        data = parts(spec.irradiance["path"])
        faces = np.stack([data["front"][0], data["back"][0]])
        layers = runtime.irradiance_layers(faces)
        m = layers.shape[1]
        tex = ctx.texture_array((m, m, 2), 4, layers.tobytes(), dtype="f4")
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        tex.use(location=3)
        keep.append(tex)
    if spec.chain is not None:
        levels, half = chain_levels(folder)
        tex = upload_cube(levels, half)
        tex.use(location=4)
        keep.append(tex)
    return keep


@functools.cache
def _framebuffer(width: int, height: int) -> Any:
    """Two RGBA32F targets of one size, kept for the process (moderngl raises a GL error when a
    framebuffer is created after the bound one was released)."""
    ctx = context()
    targets = [ctx.texture((width, height), 4, dtype="f4") for _ in range(2)]
    return ctx.framebuffer(color_attachments=targets)


def render(prog: Any, size: tuple[int, int], **uniforms: Any) -> tuple[np.ndarray, np.ndarray]:
    """Draw the harness over ``size = (width, height)``; returns (value, input) ``[H, W, 4]``
    float32, row 0 = the bottom row of the viewport (GL's first row)."""
    ctx = context()
    error = ctx.error
    assert error == "GL_NO_ERROR", f"before rendering: {error}"
    width, height = size
    fbo = _framebuffer(width, height)
    fbo.use()
    ctx.viewport = (0, 0, width, height)
    fbo.clear(0.0, 0.0, 0.0, 0.0)
    for name, value in {"u_size": (float(width), float(height)), **uniforms}.items():
        if name in prog:
            prog[name].value = value
    vao = ctx.vertex_array(prog, [])
    vao.render(vertices=3)
    ctx.finish()
    error = ctx.error
    assert error == "GL_NO_ERROR", error
    out = [
        np.frombuffer(fbo.read(components=4, attachment=i, dtype="f4"), np.float32).reshape(
            height, width, 4
        )
        for i in range(2)
    ]
    vao.release()
    return out[0], out[1]


def save_png(path: Path, image: np.ndarray, exposure: float = 0.0) -> None:
    """Tone-mapped 8-bit sRGB PNG of a linear image read back from GL (flipped: top row first)."""
    from satbake.formats.previews import tonemap, write_image

    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = np.round(tonemap(image[::-1, :, :3], exposure) * 255.0).astype(np.uint8)
    write_image(path, np.ascontiguousarray(pixels), "uint8")
