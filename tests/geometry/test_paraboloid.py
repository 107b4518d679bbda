"""Dual-paraboloid geometry (conventions.md section 3) and the antialiased resampler."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from satbake.geometry import paraboloid as pb
from satbake.source.faces import to_cube, to_dual_paraboloid
from tests.helpers.paths import SHARED_PROBES


def _random_dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_direction_round_trip_and_unit_length(rng):
    d = _random_dirs(rng, 10000)
    face, s, t = pb.dir_to_face(d)
    assert np.all(s * s + t * t <= 1 + 1e-12)
    back = pb.face_to_dir(face, s, t)
    assert np.max(np.abs(back - d)) < 1e-12
    assert np.max(np.abs(np.linalg.norm(back, axis=1) - 1)) < 1e-12


def test_axis_directions_land_where_the_convention_says():
    """+Y is the front centre, -Y the back centre, +X / -Z the rim at s = 1 / t = -1."""
    cases = {
        (0, 1, 0): (pb.FRONT, 0, 0),
        (0, -1, 0): (pb.BACK, 0, 0),
        (1, 0, 0): (pb.FRONT, 1, 0),
        (0, 0, -1): (pb.FRONT, 0, -1),
        (0, 0, 1): (pb.FRONT, 0, 1),
    }
    for d, (face, s, t) in cases.items():
        f, ss, tt = pb.dir_to_face(np.array(d, dtype=float))
        assert (int(f), float(ss), float(tt)) == (face, s, t)


def test_rim_is_a_common_seam(rng):
    angle = rng.uniform(0, 2 * math.pi, 1000)
    s, t = np.cos(angle), np.sin(angle)
    assert np.max(np.abs(pb.face_to_dir(pb.FRONT, s, t) - pb.face_to_dir(pb.BACK, s, t))) < 1e-15


def test_padding_is_the_inversion_into_the_other_face(rng):
    """A front point beyond the rim is the back-face direction at (s, t) / r^2 (never a clamp)."""
    s, t = rng.uniform(-1.6, 1.6, (2, 5000))
    r2 = s * s + t * t
    outside = r2 > 1.0
    s, t, r2 = s[outside], t[outside], r2[outside]
    for face, other in ((pb.FRONT, pb.BACK), (pb.BACK, pb.FRONT)):
        direct = pb.face_to_dir(face, s, t)
        inverted = pb.face_to_dir(other, s / r2, t / r2)
        assert np.max(np.abs(direct - inverted)) < 1e-12
        assert np.all(np.sign(direct[:, 1]) == (-1 if face == pb.FRONT else 1))


def test_texel_grid_matches_the_convention():
    size, pad = 8, 3
    c = pb.coordinates(size, pad)
    assert c.size == size + 2 * pad
    assert c[pad] == pytest.approx(-1 + 1 / size) and c[pad + size - 1] == pytest.approx(
        1 - 1 / size
    )


def test_solid_angles_are_exact():
    """Closed forms of sat-math.md 7.2: the [-1,1]^2 square, the unit disc, and J itself."""
    assert pb.texel_solid_angles(64, 0).sum() == pytest.approx(6.963358010936823, rel=1e-12)
    disc = pb.disc_solid_angles(64, 4).sum()
    assert disc == pytest.approx(2 * math.pi, rel=2e-7)  # rim texels: midpoint rule in s
    omega = pb.texel_solid_angles(256, 0)
    c = pb.coordinates(256, 0)
    midpoint = pb.solid_angle_density(c[None, :], c[:, None]) * (2 / 256) ** 2
    assert np.max(np.abs(omega / midpoint - 1)) < 1e-4  # midpoint rule error O(h^2 J'')


class _Analytic:
    """A radiance source given as a function of direction (no sampling of its own)."""

    def __init__(self, fn, texel_angle=2 * math.pi / 1024):
        self.fn, self.texel_angle = fn, texel_angle

    def lookup(self, dirs):
        return self.fn(dirs)


def test_white_furnace_constant_source_gives_constant_faces():
    source = _Analytic(lambda d: np.broadcast_to([0.2, 1.0, 7.5], d.shape).copy())
    faces = to_dual_paraboloid(source, 32)
    assert np.array_equal(
        faces.data, np.broadcast_to(np.float32([0.2, 1.0, 7.5]), faces.data.shape)
    )


@pytest.mark.parametrize(
    ("fn", "mean"),
    [
        (lambda d: np.repeat(1 + d[..., :1] ** 2, 3, -1), 4 / 3),
        (lambda d: np.repeat(np.exp(4 * d[..., 2:3]), 3, -1), math.sinh(4) / 4),
        (lambda d: np.repeat(np.where(d[..., 1:2] > 0.9, 50.0, 0.5), 3, -1), 0.5 + 49.5 * 0.05),
    ],
    ids=["x2", "exp-z", "cap"],
)
def test_resampling_conserves_energy(fn, mean):
    """Texels average the source over their footprint in solid angle: the disc mean is kept."""
    faces = to_dual_paraboloid(_Analytic(fn), 64)
    got = faces.mean_radiance()
    assert np.max(np.abs(got / mean - 1)) < 1e-3, got


def test_padding_holds_real_directions_not_clamped_values():
    """A source bright only near -Y shows up in the front face's padding corners."""
    source = _Analytic(lambda d: np.repeat(np.where(d[..., 1:2] < -0.5, 1.0, 0.0), 3, -1))
    faces = to_dual_paraboloid(source, 32, padding=20)
    c = pb.coordinates(32, 20)
    s, t = np.meshgrid(c, c)
    y = pb.face_to_dir(pb.FRONT, s, t)[..., 1]
    bright = faces.front[..., 0] > 0.99
    dark = faces.front[..., 0] < 0.01
    assert bright.any(), "the padding reaches -Y directions"
    assert np.all(y[bright] < -0.45) and np.all(y[dark] > -0.55)


def _cube_probe(rotate: float, flip_x: bool):
    """A cube-cross probe with sharp, high-range content: a 1e4 patch on a tiled pattern."""
    from tests.helpers.probes import in_memory_probe

    rng = np.random.default_rng(11)
    faces = rng.uniform(0.05, 2.0, (6, 24, 24, 3))
    faces[2, 5:8, 9:12] = 1e4
    return in_memory_probe(faces, "cross-h", rotate=rotate, flip_x=flip_x)


@pytest.mark.parametrize(("rotate", "flip_x"), [(0.0, False), (37.0, True)])
def test_compiled_resampling_equals_the_numpy_path(monkeypatch, rotate, flip_x):
    """For cube sources satbake.source.resample does the numpy path's float64 arithmetic per
    sub-sample, fused; both round to float32 at the end, so they may differ by one float32 ulp
    per texel (2^-23 relative, bounded here by 2^-22 for the float64 summation-order difference
    before rounding).  (Equirect sources are resampled by exact footprints, which the numpy path
    does not do: tests/source/test_footprint.py checks them against a float64 quadrature.)"""
    from satbake.source import resample

    probe = _cube_probe(rotate, flip_x)
    assert resample.supports(probe) and not resample.exact(probe)
    fast_faces = to_dual_paraboloid(probe, 64, padding=9, supersample=3).data
    fast_cube = to_cube(probe, 32)
    monkeypatch.setattr(resample, "supports", lambda source: False)
    slow_faces = to_dual_paraboloid(probe, 64, padding=9, supersample=3).data
    slow_cube = to_cube(probe, 32)
    for fast, slow in ((fast_faces, slow_faces), (fast_cube, slow_cube)):
        assert fast.shape == slow.shape and fast.dtype == slow.dtype == np.float32
        rel = np.abs(fast.astype(np.float64) - slow) / np.maximum(np.abs(slow), 1e-30)
        assert rel.max() <= 2.0**-22, rel.max()


def test_cached_solid_angles_are_read_only_and_exact_sums():
    """Cached tables cannot be modified by a caller; the two unit discs tile the sphere (4 pi to
    the quadrature's ~1e-7 relative at N = 64, docstring) and the full texels sum to the closed
    form over the padded square."""
    disc = pb.disc_solid_angles(64, 3)
    full = pb.texel_solid_angles(64, 3)
    assert not disc.flags.writeable and not full.flags.writeable
    assert pb.disc_solid_angles(64, 3) is disc
    assert abs(2.0 * disc.sum() / (4.0 * math.pi) - 1.0) < 1e-6
    edge = 1.0 + 2.0 * 3 / 64
    assert abs(full.sum() / (4.0 * pb._phi(np.float64(edge), np.float64(edge))) - 1.0) < 1e-12


@pytest.mark.parametrize("source", ["equirect", "cross-h"])
def test_resampling_plans_replay_bit_identically(monkeypatch, source):
    """A recorded plan replays the same sub-samples in the same order: the faces and the cube of
    a second probe of the same geometry are bit-identical to resampling it directly; another
    rotation is another geometry (its own plan, equal to its direct resampling too)."""
    from satbake.source import resample
    from satbake.source.probe import load_probe

    def probes(rotate):
        if source == "equirect":
            path = SHARED_PROBES / "bpy_world_sunrise.exr"
            first, second = load_probe(path, rotate=rotate), load_probe(path, rotate=rotate)
            second = dataclasses.replace(second, pixels=np.ascontiguousarray(second.pixels[::-1]))
            return first, second
        return _cube_probe(rotate, False), _cube_probe(rotate + 90.0, False)

    def resampled(probe):
        return to_dual_paraboloid(probe, 64, padding=3, supersample=3).data, to_cube(probe, 32)

    for rotate in (0.0, 37.0):
        first, second = probes(rotate)
        monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 0)
        resample.clear_plans()
        direct = resampled(second)
        monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 64 << 20)
        resampled(first)  # records
        assert len(resample._plans) == 2
        replayed = resampled(second)
        for a, b in zip(direct, replayed, strict=True):
            assert np.array_equal(a, b)
    resample.clear_plans()


@pytest.mark.parametrize("source", ["equirect", "cross-h"])
def test_a_plan_serves_sources_of_every_size(monkeypatch, source):
    """Plans hold face fractions, not pixels: a plan recorded on one source replays on a source
    of another size (same projection and sub-samples) bit-identically to resampling it directly,
    and no second plan is recorded."""
    from satbake.source import resample
    from satbake.source.probe import load_probe

    if source == "equirect":
        big = load_probe(SHARED_PROBES / "bpy_world_sunrise.exr")  # 1024 x 512
        small = load_probe(SHARED_PROBES / "pmndrs_warehouse.exr")  # 512 x 256
    else:
        big, small = _cube_probe(0.0, False), _cube_probe(0.0, False)
        small = dataclasses.replace(small, pixels=np.ascontiguousarray(small.pixels[:, ::2, ::2]))
    assert big.pixels.shape != small.pixels.shape

    def resampled(probe):
        return to_dual_paraboloid(probe, 64, padding=3, supersample=3).data, to_cube(
            probe, 32, max_sub=2
        )

    monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 0)
    resample.clear_plans()
    direct = resampled(small)
    monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 64 << 20)
    resampled(big)  # records
    assert len(resample._plans) == 2
    replayed = resampled(small)
    assert len(resample._plans) == 2
    for a, b in zip(direct, replayed, strict=True):
        assert np.array_equal(a, b)
    resample.clear_plans()


def test_resampling_plans_stay_within_their_budget(monkeypatch):
    """Least recently used plans go first; a plan over half the budget is not kept."""
    from satbake.source import resample
    from satbake.source.probe import load_probe

    path = SHARED_PROBES / "pmndrs_warehouse.exr"
    monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 64 << 20)
    resample.clear_plans()
    to_cube(load_probe(path), 32)
    (one,) = [resample._plan_bytes(p) for p in resample._plans.values()]
    monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 2 * one + 1)
    for rotate in (10.0, 20.0, 30.0):  # three geometries of one plan size: the last two stay
        to_cube(load_probe(path, rotate=rotate), 32)
    kept = sum(resample._plan_bytes(p) for p in resample._plans.values())
    assert len(resample._plans) == 2 and kept <= resample.PLAN_CACHE_BYTES
    assert [key[1] for key in resample._plans] == [  # ("cube-footprints", rotation, size)
        load_probe(path, rotate=r).world_to_source.tobytes() for r in (20.0, 30.0)
    ]
    monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 2 * one - 1)  # over half of it
    resample.clear_plans()
    to_cube(load_probe(path), 32)
    assert not resample._plans


@pytest.mark.parametrize(
    ("source", "kernel"), [("equirect", "cube_footprints"), ("cross-h", "cube")]
)
def test_an_interrupted_resampling_keeps_no_plan(monkeypatch, source, kernel):
    """A plan is stored only once its kernel has recorded all of it."""
    from satbake.source import resample
    from satbake.source.probe import load_probe

    monkeypatch.setattr(resample, "PLAN_CACHE_BYTES", 64 << 20)
    resample.clear_plans()

    run = resample._run

    def interrupted(name, *args):
        if name == kernel:
            raise KeyboardInterrupt
        run(name, *args)

    monkeypatch.setattr(resample, "_run", interrupted)
    probe = (
        load_probe(SHARED_PROBES / "pmndrs_warehouse.exr")
        if source == "equirect"
        else _cube_probe(0.0, False)
    )
    with pytest.raises(KeyboardInterrupt):
        to_cube(probe, 16)
    assert not resample._plans
