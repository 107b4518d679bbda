"""Proof by rendering: the emitted runtime shader, fed the bake's own files, against float64.

Every test renders with moderngl on EGL (Mesa llvmpipe in CI) using the bake's shipped
``satbake_ibl.glsl`` and its textures uploaded as docs/runtime-shader.md says
(``tests/helpers/render.py``), and compares every pixel with a CPU evaluation at the float32 inputs
the shader used (a second render target holds them):

* ``satbake_specular`` (SAT tables) and ``satbake_diffuse`` against the float64 evaluation of the
  same definition from the same tables (``tests/helpers/runtime_eval.py``, parameters from
  ``satbake.runtime.spec``): within the per-pixel float32 bound of ``runtime.Evaluation.bound``
  (derived in docs/runtime-shader.md, "Tolerances");
* ``satbake_chain_specular`` (the KTX2 cube chain) against ``satbake.check.groundtruth`` (the brute
  force float64 prefilter of the source probe, what ``satbake verify`` uses) at the pixels'
  directions, within the chain's measured error plus the interpolation of its texels.

Rendered images are written to ``artifacts/`` (PNG, ACES tone-mapped).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from satbake.check import groundtruth as gt
from satbake.formats.exr import read_exr_parts
from satbake.geometry import projections as proj
from satbake.manifest import read_manifest
from satbake.prefilter.lobes import Lobe
from tests.helpers import bakes, render
from tests.helpers import runtime_eval as runtime
from tests.helpers.paths import ROOT

ARTIFACTS = ROOT / "artifacts"
SPHERE = (96, 96)  # orthographic unit sphere: 7238 shaded pixels
PANORAMA = (128, 64)  # equirect: every direction, both faces, the seam band, the poles


@pytest.fixture(scope="module")
def sunrise():
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    keep = render.upload(folder)
    yield folder, manifest, render.program(folder)
    del keep


def _compare(value: np.ndarray, inputs: np.ndarray, evaluation: runtime.Evaluation, what: str):
    """Assert |GPU - CPU| <= bound at every pixel; returns (max relative error, max err/bound)."""
    err = np.abs(value - evaluation.value)
    ratio = err / evaluation.bound
    rel = err / np.maximum(np.abs(evaluation.value), 1e-30)
    worst = np.unravel_index(np.argmax(ratio), ratio.shape)[0]
    assert np.all(np.isfinite(value)), f"{what}: non-finite pixels"
    assert ratio.max() <= 1.0, (
        f"{what}: |GPU - CPU| exceeds the float32 bound at {int((ratio > 1).any(axis=1).sum())} "
        f"pixels; worst: input {inputs[worst]}, GPU {value[worst]}, CPU {evaluation.value[worst]}, "
        f"bound {evaluation.bound[worst]}"
    )
    return float(rel.max()), float(ratio.max())


def _sat(folder: Path, manifest: dict) -> runtime.SatRuntime:
    spec = runtime.runtime_spec(manifest)
    return runtime.SatRuntime(spec, runtime.load_tables(folder, manifest))


@pytest.mark.parametrize(
    ("view", "size", "roughness"),
    [
        (0, SPHERE, "ramp"),  # roughness 0 .. max across the sphere: every grid bracket
        (1, PANORAMA, "max"),  # the widest kernels, everywhere on both faces and the seam
        (1, PANORAMA, "mid"),  # halfway between two grid levels
    ],
    ids=["sphere-ramp", "panorama-max", "panorama-mid"],
)
def test_sat_specular_matches_float64_at_every_pixel(sunrise, view, size, roughness):
    """The shader's SAT filter (wrap tables, 64- and 128-bit, both faces, seam blend, width blend,
    roughness blend, exact integer decode) equals the float64 definition within float32 error:
    a wrong limb order, carry, anchor, width or face shows as errors of order 1."""
    folder, manifest, prog = sunrise
    sat = _sat(folder, manifest)
    grid = sat.spec.roughness
    assert len(grid) >= 3, f"the test bake should have >= 2 SAT roughness levels, has {grid}"
    uniform = {
        "ramp": -sat.spec.max_roughness,
        "max": sat.spec.max_roughness,
        "mid": 0.5 * (grid[1] + grid[2]),
    }[roughness]
    value, inputs = render.render(prog, size, u_view=view, u_function=0, u_roughness=uniform)
    mask = value[..., 3] > 0.0
    evaluation = sat.specular(inputs[..., :3][mask], inputs[..., 3][mask])
    # Tolerance, per pixel and channel (runtime.Evaluation.bound, docs/runtime-shader.md):
    #   step / 2 (the encoding's bound; both sides read the same integers, so it is only a margin)
    # + 64 u |L|           float32 decode and blends of positive terms, u = 2^-24
    # + 16 u M x slopes    texel-position error x |difference of the interpolated anchors|
    # + 16 u (T + 1) x |F(w0 + 1) - F(w0)|   width-blend fraction error
    # + 8 u (1 + 1 / dr) x |L_k+1 - L_k|     roughness-blend fraction error
    # + (4 u / 2 eps + 2 u) x |L_front - L_back|  seam-blend fraction error
    rel, ratio = _compare(value[..., :3][mask], inputs[mask], evaluation, "satbake_specular")
    print(
        f"satbake_specular {size} r={roughness}: max rel error {rel:.3g}, max err/bound {ratio:.3g}"
    )
    exposure = -math.log2(max(float(np.median(evaluation.value)), 1e-6) / 0.18)
    render.save_png(
        ARTIFACTS / f"sat_specular_{bakes.PROBE_NAME}_{view}_{roughness}.png", value, exposure
    )


def test_sat_specular_at_texel_centres_is_the_bakes_filter(sunrise):
    """At integer texel centres the runtime filter (interpolated anchors) is exactly
    ``SatTable.sample`` (the bake's centred kernel, both anchor parities)."""
    folder, manifest, _ = sunrise
    sat = _sat(folder, manifest)
    rng = np.random.default_rng(3)
    for (order, face), table in sat.tables.items():
        rows = rng.integers(120, 280, 64)
        cols = rng.integers(120, 280, 64)
        for width in (1, 4, 7, 16):
            ours = sat.at_texels(order, face, rows, cols, width)
            ref = table.sample(rows, cols, width)
            np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=0.0)


def test_paper_tables_follow_their_float_bound():
    """The paper's float32 tables through the same shader: within their own (large) float32 bound;
    the relative error shows why ``wrap`` is the default (docs/encodings.md)."""
    folder = bakes.bake("sunrise-paper")
    manifest = read_manifest(folder)
    keep = render.upload(folder)
    prog = render.program(folder)
    sat = _sat(folder, manifest)
    value, inputs = render.render(
        prog, SPHERE, u_view=0, u_function=0, u_roughness=-sat.spec.max_roughness
    )
    mask = value[..., 3] > 0.0
    evaluation = sat.specular(inputs[..., :3][mask], inputs[..., 3][mask])
    # Same bound, with |L| replaced by the absolute read combination sum |c S| / w^2n + |mu|:
    # a float32 sum of (n + 1)^2 terms is off by gamma_15 x that (Higham 4.2), within 64 u.
    rel, ratio = _compare(value[..., :3][mask], inputs[mask], evaluation, "paper")
    print(f"paper tables: max rel error {rel:.3g} (wrap: ~1e-5), max err/bound {ratio:.3g}")
    del keep


@pytest.mark.parametrize("view", [0, 1], ids=["sphere", "panorama"])
def test_diffuse_matches_float64_at_every_pixel(sunrise, view):
    """``satbake_diffuse`` is the bilinear lookup of irradiance_dp.exr with the seam blend."""
    folder, manifest, prog = sunrise
    spec = runtime.runtime_spec(manifest)
    assert spec.irradiance is not None
    value, inputs = render.render(
        prog, SPHERE if view == 0 else PANORAMA, u_view=view, u_function=1, u_roughness=0.0
    )
    mask = value[..., 3] > 0.0
    data = read_exr_parts(folder / spec.irradiance["path"])
    faces = np.stack([data["front"][0], data["back"][0]])
    evaluation = runtime.diffuse(
        faces, spec.irradiance["size"], spec.irradiance["padding"], inputs[..., :3][mask]
    )
    # Tolerance: 8 u |E| (three lerps of positive terms) + 16 u M x |neighbour differences|
    # (position error) + the seam-blend term, as for the specular.
    rel, ratio = _compare(value[..., :3][mask], inputs[mask], evaluation, "satbake_diffuse")
    print(f"satbake_diffuse: max rel error {rel:.3g}, max err/bound {ratio:.3g}")
    render.save_png(ARTIFACTS / f"diffuse_{bakes.PROBE_NAME}_{view}.png", value)


def _relative(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """satbake verify's metric: |est - ref|_1 / |ref|_1 over R, G, B."""
    return np.abs(est - ref).sum(axis=-1) / np.abs(ref).sum(axis=-1)


def _cube_bilinear(level: np.ndarray, dirs: np.ndarray):
    """GL bilinear taps within the face (no seams): (face, rows [K, 4], cols [K, 4], weights
    [K, 4], inside) for a cube level [6, S, S, C]; ``inside`` is False within half a texel of a
    face edge, where GL's seamless filtering reads the neighbouring face."""
    size = level.shape[1]
    face, x, y = proj.dir_to_cube(dirs, size)
    x, y = x - 0.5, y - 0.5
    inside = (x >= 0.0) & (y >= 0.0) & (x <= size - 1.0) & (y <= size - 1.0)
    x = np.clip(x, 0.0, size - 1.0)
    y = np.clip(y, 0.0, size - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(size - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(size - 2, 0))
    fx, fy = x - x0, y - y0
    x1, y1 = np.minimum(x0 + 1, size - 1), np.minimum(y0 + 1, size - 1)
    rows = np.stack([y0, y0, y1, y1], axis=1)
    cols = np.stack([x0, x1, x0, x1], axis=1)
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    return face, rows, cols, weights, inside


def test_chain_matches_ground_truth(sunrise):
    """The baked cube chain (KTX2, half floats) sampled by ``satbake_chain_specular`` at each
    level's roughness: every pixel reads the right mip, face and texels (GL bilinear equals the
    CPU's within the filter's precision), and the error against the float64 ground truth is the
    chain's own measured error plus the interpolation of its texels."""
    folder, manifest, prog = sunrise
    spec = runtime.runtime_spec(manifest)
    assert spec.chain is not None
    levels, _ = render.chain_levels(folder)
    from satbake.pipeline.flow import load
    from satbake.settings import Settings

    settings = Settings.from_mapping(
        {k: v for k, v in manifest["settings"].items() if k != "extra"}
    )
    source = gt.source_texels(load(bakes.PROBE, settings))
    rng = np.random.default_rng(11)
    rows = []
    for k, r in enumerate(spec.chain["roughness"]):
        value, inputs = render.render(prog, PANORAMA, u_view=1, u_function=2, u_roughness=float(r))
        assert np.isclose(float(runtime.chain_lod(r, spec.chain["roughness"])), k)
        pick = rng.choice(PANORAMA[0] * PANORAMA[1], 300, replace=False)
        dirs = inputs[..., :3].reshape(-1, 3)[pick].astype(np.float64)
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        est = value[..., :3].reshape(-1, 3)[pick].astype(np.float64)
        level = levels[k][..., :3].astype(np.float64)
        face, rr, cc, w, inside = _cube_bilinear(level, dirs)
        texels = level[face[:, None], rr, cc]  # [K, 4, 3]
        cpu = np.einsum("kt,ktc->kc", w, texels)
        # 1. Mapping: GL's bilinear read of mip k equals the CPU's away from face edges.  llvmpipe
        #    quantises texel-space coordinates to 8 fractional bits (sat-math.md 5.1: GPUs do), so
        #    a tap weight may be off by 2^-9: |GPU - CPU| <= 2^-8 x max |texel differences| + half
        #    rounding of the result (2^-11 relative).
        spread = texels.max(axis=1) - texels.min(axis=1)
        tolerance = 2.0**-8 * spread + 2.0**-11 * np.abs(cpu) + 1e-7
        bad = inside[:, None] & (np.abs(est - cpu) > tolerance)
        assert not bad.any(), (
            f"level {k}: GL sampling differs from bilinear at {int(bad.any(axis=1).sum())} pixels"
        )
        if r == 0.0:
            continue  # a delta lobe: level 0 is the footprint average, checked by satbake verify
        lobe = Lobe(spec.chain["lobe"], float(r))
        ref = gt.prefiltered(source, dirs, lobe)
        tap_dirs = proj.cube_to_dir(face[:, None], cc + 0.5, rr + 0.5, level.shape[1])
        tap_ref = gt.prefiltered(source, tap_dirs.reshape(-1, 3), lobe).reshape(texels.shape)
        err = _relative(est, ref)
        # 2. Accuracy.  Per pixel, by the triangle inequality, with the bilinear weights w:
        #    |est - ref| <= sum w |texel - GT(texel)|   (the chain's error at the texels it reads)
        #                 + |sum w GT(texel) - ref|     (interpolating the exact prefilter)
        #                 + |est - sum w texel|         (check 1)
        #    so the mean and p99 of err must stay within those of the first two terms plus
        #    check 1's tolerance; 10 % margin for the edge pixels, whose taps are approximated.
        texel_err = np.einsum("kt,kt->k", w, _relative(texels, tap_ref))
        interp_err = _relative(np.einsum("kt,ktc->kc", w, tap_ref), ref)
        slack = np.abs(tolerance).sum(axis=-1) / np.abs(ref).sum(axis=-1)
        allowed = texel_err + interp_err + slack
        stats = {
            "level": k,
            "roughness": r,
            "size": level.shape[1],
            "mean": float(err.mean()),
            "p99": float(np.quantile(err, 0.99)),
            "allowed mean": float(1.1 * allowed.mean()),
            "allowed p99": float(1.1 * np.quantile(allowed, 0.99)),
            "texel mean": float(texel_err.mean()),
            "interpolation mean": float(interp_err.mean()),
        }
        rows.append(stats)
        assert stats["mean"] <= stats["allowed mean"], stats
        assert stats["p99"] <= stats["allowed p99"], stats
        render.save_png(ARTIFACTS / f"chain_{bakes.PROBE_NAME}_{k}.png", value)
    for stats in rows:
        print("chain", ", ".join(f"{key} {value:.4g}" for key, value in stats.items()))


def test_example_shader_renders_the_readme_spheres(sunrise):
    """The complete example material (gl/examples, as the bake emitted it) on five metallic
    spheres, roughness 0.05 .. 1 (SAT filter, then the chain), over the chain's sharpest level;
    written to artifacts/ (docs/images/ holds a copy for the README)."""
    folder, manifest, _ = sunrise
    ctx = render.context()
    keep = render.upload(folder)
    lut = _upload_lut(folder, manifest)
    image = _spheres(ctx, folder, (640, 200), (0.05, 0.1, 0.3, 0.6, 1.0))
    assert np.all(np.isfinite(image)) and image[..., :3].max() > 0.0
    path = ARTIFACTS / f"sphere_{bakes.PROBE_NAME}.png"
    render.save_png(path, image, exposure=-1.0)
    assert path.stat().st_size > 1000
    del keep, lut


def _upload_lut(folder: Path, manifest: dict):
    import moderngl
    import OpenEXR

    (entry,) = [e for e in manifest["files"] if e["role"] == "brdf_lut" and e["format"] == "exr"]
    with OpenEXR.File(str(folder / entry["path"]), separate_channels=True) as exr:
        channels = exr.parts[0].channels
        lut = np.stack([channels["R"].pixels, channels["G"].pixels], axis=-1).astype(np.float32)
    tex = render.context().texture((lut.shape[1], lut.shape[0]), 2, lut.tobytes(), dtype="f4")
    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x = tex.repeat_y = False
    tex.use(location=5)
    return tex


def _sphere_mesh(rows: int = 48, cols: int = 96) -> tuple[np.ndarray, np.ndarray]:
    theta = np.linspace(0.0, math.pi, rows + 1)
    phi = np.linspace(0.0, 2.0 * math.pi, cols + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    pos = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], axis=-1)
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = (i * (cols + 1) + j).ravel()
    b, c, d = a + 1, a + cols + 1, a + cols + 2
    index = np.stack([a, c, b, b, c, d], axis=-1).ravel().astype(np.uint32)
    return pos.reshape(-1, 3).astype(np.float32), index


def _spheres(ctx, folder: Path, size: tuple[int, int], roughness: tuple[float, ...]) -> np.ndarray:
    import moderngl

    width, height = size
    vert = (folder / "satbake_example.vert").read_text()
    frag = (folder / "satbake_example.frag").read_text()
    prog = ctx.program(vertex_shader=vert, fragment_shader=frag)
    background = render.program(folder, "background.frag")
    pos, index = _sphere_mesh()
    vbo = ctx.buffer(np.concatenate([pos, pos], axis=1).astype(np.float32).tobytes())
    ibo = ctx.buffer(index.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f", "a_position", "a_normal")], ibo)
    color = ctx.texture(size, 4, dtype="f4")
    depth = ctx.depth_renderbuffer(size)
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    fbo.use()
    ctx.viewport = (0, 0, width, height)
    fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
    eye = np.array([0.0, 0.0, 9.0])
    focal = 1.0 / math.tan(math.radians(13.0))  # vertical half-angle 13 degrees
    camera = np.eye(3)  # right +X, up +Y, backward +Z: looking down -Z
    background["u_size"].value = (float(width), float(height))
    background["u_camera"].write(camera.T.astype(np.float32).tobytes())
    background["u_focal"].value = float(focal) / 2.0
    background["u_exposure"].value = 0.0
    ctx.vertex_array(background, []).render(vertices=3)
    ctx.enable(moderngl.DEPTH_TEST)
    aspect = width / height
    near, far = 0.1, 100.0
    proj_m = np.array(
        [
            [focal / aspect, 0, 0, 0],
            [0, focal, 0, 0],
            [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
            [0, 0, -1, 0],
        ]
    )
    view = np.eye(4)
    view[:3, 3] = -eye
    view_projection = proj_m @ view
    material = ctx.buffer(reserve=48)
    transform = ctx.buffer(reserve=128)
    material.bind_to_uniform_block(0)
    transform.bind_to_uniform_block(1)
    count = len(roughness)
    for k, r in enumerate(roughness):
        model = np.eye(4) * 0.9
        model[3, 3] = 1.0
        model[0, 3] = 2.1 * (k - (count - 1) / 2.0)
        transform.write(np.concatenate([model.T.ravel(), view_projection.T.ravel()]).astype("f4"))
        data = np.zeros(12, dtype=np.float32)
        data[0:4] = (0.95, 0.93, 0.88, 1.0)  # a slightly warm metal
        data[4:7] = eye
        data[8], data[9], data[10] = 1.0, r, 0.0
        material.write(data.tobytes())
        vao.render(moderngl.TRIANGLES)
    ctx.disable(moderngl.DEPTH_TEST)
    ctx.finish()
    error = ctx.error
    assert error == "GL_NO_ERROR", error
    return np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(height, width, 4)
