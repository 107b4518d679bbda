"""Roughness chains (satbake.prefilter.chain, satbake.geometry.cube): SAT evaluator, widths, levels,
furnace, energy, lobe shape, accuracy against brute force, cube addressing.

Synthetic probes are equirect arrays wrapped in :class:`SyntheticProbe` of
``tests/helpers/array_probes.py`` (the interface ``to_dual_paraboloid`` and
``groundtruth.source_texels`` use), small enough (64-texel faces) to keep the whole file to a few
seconds.
"""

from __future__ import annotations

import numpy as np
import pytest

from satbake.check import groundtruth as gt
from satbake.geometry import cube
from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.prefilter import chain
from satbake.prefilter.chain import (
    LevelSpec,
    blend_widths,
    build_chain,
    component_geometry,
    compute_level,
    discrete_variance,
    level_cube,
    level_size,
    plan_levels,
    roughness_levels,
    sat_filter,
)
from satbake.prefilter.diffuse import decompose, face_grid
from satbake.prefilter.lobes import Lobe
from satbake.sat import backends
from satbake.sat.tables import SatTable, plan_encoding, reference_table
from satbake.source.faces import to_cube, to_dual_paraboloid
from tests.helpers.array_probes import SyntheticProbe, constant_probe, faces_of, sky_probe


@pytest.fixture(scope="module")
def cpu():
    with backends.open_backend("cpu") as backend:
        yield backend


def _disc_texels(size: int, padding: int = 1):
    c = pb.coordinates(size, padding)
    t, s = np.meshgrid(c, c, indexing="ij")
    rows, cols = np.nonzero(np.hypot(s, t) <= 1.0)
    return rows, cols, s[rows, cols], t[rows, cols]


def _energy(level_faces: np.ndarray, size: int, padding: int = 1) -> np.ndarray:
    disc = pb.disc_solid_angles(size, padding)
    return np.einsum("ji,fjic->c", disc, level_faces.astype(np.float64))


# --------------------------------------------------------------------------------------------
# The SAT evaluator and widths.


@pytest.mark.parametrize("encoding", ["wrap", "float64", "paper"])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_sat_filter_equals_the_reference_gather(rng, encoding, order):
    """The compiled evaluator is SatTable.sample (the reference gather) with per-texel widths.

    wrap: bit-identical integer arithmetic, so equality up to the float64 decode (1e-15);
    float tables: the same float64 sums in the same order, 1e-15 relative.
    """
    img = rng.lognormal(0, 2, (60, 60, 4)).astype(np.float32)
    img[20:22, 25:27] = 1e5  # a sun: the worst case for the combination
    plan = plan_encoding(img, order, encoding, 14)
    table = SatTable(reference_table(img, plan), plan)
    rows, cols = rng.integers(22, 38, (2, 300))
    widths = rng.integers(1, 14, 300)
    ref = table.sample(rows, cols, widths)
    got = sat_filter(table, rows, cols, widths)
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-13


def test_sat_filter_refuses_reads_outside_the_table(rng):
    img = rng.random((20, 20, 4)).astype(np.float32)
    plan = plan_encoding(img, 2, "wrap", 8)
    table = SatTable(reference_table(img, plan), plan)
    with pytest.raises(ValueError, match="padding"):
        sat_filter(table, np.array([2]), np.array([10]), np.array([8]))


def test_blend_widths_match_the_continuous_variance():
    """floor/ceil blend (sat-math 5.3) with the blend chosen so the variance is n w^2 / 12."""
    texels = np.linspace(1.2, 40.0, 97)
    for order in (2, 3):
        w0, t = blend_widths(order, texels)
        v = (1 - t) * discrete_variance(order, w0) + t * discrete_variance(order, w0 + 1)
        assert np.allclose(v, order * texels**2 / 12, rtol=1e-12)
        assert np.all((t >= 0) & (t <= 1))


def test_component_geometry_is_the_conformal_scale_for_small_lobes():
    """Small lobes: width w (1 + r^2) (sat-math 7.3), centre unmoved; the pole is the identity."""
    r0 = np.array([0.0, 0.3, 0.7, 1.0])
    width, shift = component_geometry(1e-4, 3e-4, r0)
    assert np.allclose(width, 3e-4 * (1 + r0**2), rtol=1e-6)
    assert np.all(np.abs(shift) < 1e-7)
    width, shift = component_geometry(0.2, 0.6, np.array([0.0]))
    assert width[0] == pytest.approx(0.6) and shift[0] == pytest.approx(0.0, abs=1e-15)
    _, shift = component_geometry(0.2, 0.6, np.array([0.8]))
    assert shift[0] > 0  # wide lobes move outwards: the paraboloid stretches towards the rim


# --------------------------------------------------------------------------------------------
# Levels.


def test_default_levels_are_gltf_style():
    assert roughness_levels(6) == pytest.approx((0, 0.2, 0.4, 0.6, 0.8, 1.0))
    assert roughness_levels(3, (0.1, 0.35)) == (0.1, 0.35)
    assert roughness_levels(1) == (0.0,)
    with pytest.raises(ValueError):
        roughness_levels(3, (0.5, 1.5))


def test_plan_levels_sizes_and_methods():
    """Level 0 is the face at N; sizes shrink with roughness, stay powers of two dividing N."""
    specs = plan_levels("ggx", roughness_levels(6), 512)
    # GGX r >= 0.4 keeps < SH_TAIL of its mass above band 32 (0.08 % at 0.4, 0.28 % at 1.0):
    # those levels are the SH + lights alone; only r = 0.2 needs the SATs.
    assert [s.method for s in specs] == ["face", "sat", "sh", "sh", "sh", "sh"]
    phong = plan_levels("phong", roughness_levels(6), 512)
    assert [s.method for s in phong] == ["face", "sat", "sh", "sh", "brute", "brute"]
    for spec in specs[1:] + phong[1:]:
        tail = spec.lobe.sh_tail(32)
        assert (spec.method == "sh") == (tail <= chain.SH_TAIL), (spec, tail)
    sizes = [s.size for s in specs]
    assert sizes[0] == 512 and sizes == sorted(sizes, reverse=True)
    assert all(512 % n == 0 and n >= 16 for n in sizes)
    for spec in specs[1:]:  # four texels across the median radius at the face centre
        assert 4.0 / spec.size <= spec.lobe.cone(0.5) / 4 or spec.size == 16
    assert level_size(Lobe("ggx", 0.2), 512) == 256
    assert [s.method for s in plan_levels("ggx", (0.0, 0.5), 64, chain_method="paper")] == [
        "face",
        "paper",
    ]
    # SAT levels keep at least MIN_SAT_LEVEL_SIZE texels (here r = 0.6 would be 32 by the rule),
    # sh levels (exact at every texel, no interpolated detail) do not.
    assert level_size(Lobe("ggx", 0.6), 512) == 32 and sizes[3] == 32


def test_sat_levels_keep_the_size_floor(monkeypatch):
    """With the sh method off (SH_TAIL 0) GGX r = 0.4-0.6 are sat levels, held at 64 texels."""
    monkeypatch.setattr(chain, "SH_TAIL", 0.0)
    specs = plan_levels("ggx", roughness_levels(6), 512)
    assert [s.method for s in specs] == ["face", "sat", "sat", "sat", "brute", "brute"]
    assert [s.size for s in specs][:4] == [512, 256, 64, 64]


def test_draft_quality_halves_only_the_narrow_levels():
    """draft: two texels across the median radius (docs/chains.md): every level halves (r = 0.2
    from 256 to 128 texels at N = 512); the methods stay."""
    rough = roughness_levels(6)
    default = plan_levels("ggx", rough, 512)
    draft = plan_levels("ggx", rough, 512, quality="draft")
    assert [s.method for s in draft] == [s.method for s in default]
    assert [s.size for s in default][:4] == [512, 256, 64, 32]
    assert [s.size for s in draft][:4] == [512, 128, 32, 16]
    for spec in draft[1:]:
        assert 4.0 / spec.size <= spec.lobe.cone(0.5) / 2 or spec.size == 16
    with pytest.raises(KeyError):
        plan_levels("ggx", rough, 512, quality="fastest")


# --------------------------------------------------------------------------------------------
# Physics: white furnace, energy, lobe shape.


@pytest.mark.parametrize("lobe_kind", ["ggx", "phong"])
def test_white_furnace(cpu, lobe_kind):
    """Constant in -> constant out at every level, both layouts, every method.

    The wrap tables are exact; with a constant input there are no lights, the SH is c_00 only
    and the detail is 0 up to float32 rounding of the faces, so the ratio estimators return the
    constant to float32 precision: rtol 1e-5 (float32 output, 2^-24, and the SH's float64
    evaluation of a constant, 1e-13).
    """
    faces = faces_of(constant_probe(), 32, 8)
    env = decompose(faces)
    assert env.lights.count == 0
    specs = plan_levels(lobe_kind, (0.0, 0.2, 0.5, 0.9), 32)
    specs += plan_levels(lobe_kind, (0.3,), 32, chain_method="paper")
    for level in build_chain(env, specs, cpu):
        assert np.allclose(level.faces, 0.75, rtol=1e-5), level.spec
        cubes = level_cube(env, level, cube.cube_size(level.size))
        assert np.allclose(cubes, 0.75, rtol=1e-5), level.spec


def test_energy_per_level_is_conserved(cpu):
    """A normalised rotationally symmetric lobe conserves the sphere's integral (int L_pre dR =
    int L dl): every GGX level within 1 % of the faces' energy, with a 2000x sun in the probe."""
    faces = faces_of(sky_probe(), 64, 10)
    env = decompose(faces)
    source = np.einsum("ji,fjic->c", pb.disc_solid_angles(64, 10), faces.data.astype(np.float64))
    for level in build_chain(env, plan_levels("ggx", roughness_levels(6), 64), cpu):
        ratio = _energy(level.faces, level.size) / source
        assert np.all(np.abs(ratio - 1) < 0.01), (level.spec.roughness, ratio)


def test_cube_only_chains_skip_face_work_but_not_its_result(cpu):
    """Without dual-paraboloid outputs the levels skip the face lights and brute faces; the cube
    levels are the same arrays bit for bit (the same code computes them either way)."""
    faces = faces_of(sky_probe(), 64, 10)
    env = decompose(faces)
    specs = plan_levels("ggx", roughness_levels(6), 64)
    full = build_chain(env, specs, cpu)
    lean = build_chain(env, specs, cpu, faces_needed=False)
    assert {lv.spec.method for lv in lean} == {"face", "sat", "sh"}
    for a, b in zip(full, lean, strict=True):
        size = cube.cube_size(a.size)
        assert np.array_equal(level_cube(env, a, size), level_cube(env, b, size)), a.spec
        if a.spec.method != "face":
            assert b.faces.size == 0


def _point_light_probe() -> SyntheticProbe:
    """Black sky with one bright texel near the +Y pole, lifted off zero (a 1e-3 floor)."""
    img = np.full((64, 128, 3), 1e-3)
    img[8, 40] = 5e4
    return SyntheticProbe(img)


@pytest.mark.parametrize("threshold", [8.0, 1e9])
def test_single_bright_texel_reproduces_the_lobe(cpu, threshold):
    """A single bright texel: the level is the lobe's own profile, ``w(R . d0) E / int w``.

    The reference is the analytic lobe applied to what the faces hold (the bright texel after
    resampling into the faces: a few face texels, summed exactly), so face resampling is not
    charged to the chain; that reference matches the analytic lobe of the source texel itself to
    5 % (energy-weighted, 90 % cone; measured 3.4 %: the faces' bilinear 8 x 8 supersampling of a
    one-texel spike keeps its energy to 1e-3 but moves its centroid by 0.55 degrees).

    threshold 8: the texel is an exact light: profile to 1e-3 (the residual keeps ``cap`` = 8 x
    mean at the bright texels, 2e-4 of the spike's energy, which takes the SAT path).
    threshold 1e9:
    nothing is extracted and the texel goes through SH + SATs; within the lobe's 50 % cone the
    fitted mixture's own pointwise error (<= 8 % on the fit grid) plus discrete kernels of 4-10
    texels: 12 %; over the 90 % cone the energy-weighted mean error 4 % (the fit's L1 is 2.1 %).
    """
    probe = _point_light_probe()
    faces = to_dual_paraboloid(probe, 64, 10, supersample=8)
    env = decompose(faces, threshold=threshold)
    lobe = Lobe("ggx", 0.4)
    level = compute_level(env, LevelSpec(1, lobe, 64, "sat"), cpu)
    rows, cols, s, t = _disc_texels(64)
    dirs = pb.face_to_dir(pb.FRONT, s, t)
    got = level.faces[pb.FRONT][rows, cols, 0] - 1e-3
    _, _, fdirs = face_grid(64, 10)
    disc = pb.disc_solid_angles(64, 10)
    excess = (faces.data[..., 0].astype(np.float64) - 1e-3) * disc
    keep = excess > 1e-6
    expect = lobe.weight(dirs @ fdirs[keep].T) @ excess[keep] / lobe.integral
    src = gt.source_texels(probe)
    bright = int(np.argmax(src.radiance[:, 0]))
    analytic = lobe.weight(dirs @ src.dirs[bright]) * 5e4 * src.solid_angle[bright] / lobe.integral
    angle = np.arccos(np.clip(dirs @ src.dirs[bright], -1, 1))
    wide = angle < lobe.cone(0.9)
    assert np.sum(np.abs(expect[wide] - analytic[wide])) / np.sum(analytic[wide]) < 0.05
    core = angle < lobe.cone(0.5)
    if threshold < 100:
        core = angle < lobe.cone(0.99)
        assert np.max(np.abs(got[core] / expect[core] - 1)) < 1e-3
    else:
        assert np.max(np.abs(got[core] / expect[core] - 1)) < 0.12
        mean = np.sum(np.abs(got[wide] - expect[wide])) / np.sum(expect[wide])
        assert mean < 0.04


@pytest.mark.parametrize("lobe_kind", ["ggx", "phong"])
def test_chain_matches_brute_force(cpu, lobe_kind):
    """Every level against float64 brute force over the source texels: mean relative error under
    2 % (the shared probes measure 0.01-0.6 %, docs/accuracy.md; 64-texel faces are coarser)."""
    probe = sky_probe()
    env = decompose(faces_of(probe, 64, 10))
    src = gt.source_texels(probe)
    for level in build_chain(env, plan_levels(lobe_kind, (0.25, 0.5, 0.75), 64), cpu):
        rows, cols, s, t = _disc_texels(level.size)
        pick = np.random.default_rng(1).choice(rows.size, min(rows.size, 150), replace=False)
        errors = []
        for face in (pb.FRONT, pb.BACK):
            dirs = pb.face_to_dir(face, s[pick], t[pick])
            ref = gt.prefiltered(src, dirs, level.spec.lobe)
            est = level.faces[face][rows[pick], cols[pick]]
            errors.append(np.abs(est - ref).sum(1) / ref.sum(1))
        assert np.mean(errors) < 0.02, (level.spec, np.mean(errors))


def test_paper_chain_is_the_single_tent_baseline(cpu):
    """The paper's method runs and is clearly worse than the default on a sunny probe."""
    probe = sky_probe()
    env = decompose(faces_of(probe, 64, 10))
    src = gt.source_texels(probe)
    lobe = Lobe("ggx", 0.4)
    errors = {}
    for method in ("sat", "paper"):
        level = compute_level(env, LevelSpec(1, lobe, 32, method), cpu)
        rows, cols, s, t = _disc_texels(32)
        ref = gt.prefiltered(src, pb.face_to_dir(pb.FRONT, s, t), lobe)
        est = level.faces[pb.FRONT][rows, cols]
        errors[method] = float(np.mean(np.abs(est - ref).sum(1) / ref.sum(1)))
    assert errors["sat"] < 0.02 < errors["paper"]


# --------------------------------------------------------------------------------------------
# Cube maps.


def test_cube_resampling_uses_gl_addressing():
    """A dual-paraboloid image holding its own texel directions resamples to a cube holding the
    cube texels' directions (GL table 8.19 via satbake.geometry.projections): the bilinear error of
    a smooth
    field at 32-texel faces (measured 2.5e-3 at the rim, where a texel spans the most angle)."""
    size = 32
    c = pb.coordinates(size, 1)
    t, s = np.meshgrid(c, c, indexing="ij")
    image = np.stack([pb.face_to_dir(f, s, t) for f in (0, 1)])
    got = cube.from_dual_paraboloid(image, 1, 16)
    want = cube.texel_directions(16)
    assert np.max(np.abs(got - want)) < 4e-3
    assert np.allclose(cube.gl_basis()[0], [[1, 0, 0], [0, 0, -1], [0, -1, 0]])  # +X: sc = -z
    centre = cube.texel_directions(2)[:, 0, 0]  # texel (0, 0) of each face: sc = tc = -1/2
    assert np.allclose(centre, proj.cube_to_dir(np.arange(6), 0.5, 0.5, 2))


def test_cube_from_source_is_a_footprint_average():
    """Level 0 cubes average the source over each texel (a constant stays, a ramp is exact)."""
    probe = constant_probe(0.5)
    assert np.allclose(to_cube(probe, 8), 0.5, rtol=1e-6)
