"""``satbake verify``: check a bake's chain and irradiance outputs against float64 brute force.

For every output the manifest lists (role ``chain``: one check per level and layout; role
``irradiance``: one per layout), a seeded random sample of texels is evaluated by
:mod:`satbake.check.groundtruth` over the *source* probe's texels (re-read with the manifest's
reading settings), and compared with what the EXR files hold:

* chain level of roughness r > 0: the lobe's prefiltered radiance at the texel's direction;
* chain level r = 0 (the unfiltered face): the texel's footprint average of the source, as the
  bake defines it (manifest ``resampling``): for exact footprints (equirect sources) the pixels
  as constant rectangles, 64 x 64 sub-samples each reading the pixel it falls in
  (``groundtruth.PixelReader``; texels off by over 0.2 % are checked again at 256 x 256, where
  the quadrature's own error is about 0.2 %); otherwise ``Probe.lookup``, 12 x 12 sub-samples;
  both weighted by solid angle;
* irradiance: ``E(N) / pi`` at the texel's normal.

Texels sampled: dual-paraboloid texels whose centre lies in the disc r <= 1 + 1 / N (those a
lookup by direction reads), both faces; cube texels on all six faces.  Per check:

* relative error of a texel ``|est - ref|_1 / |ref|_1`` (L1 over R, G, B);
* mean, p99 and max over the sample;
* energy ratio: the output's solid-angle-weighted integral over the whole sphere (every texel of
  the output, exact texel solid angles, dual-paraboloid discs counted once) divided by the
  source's.  Normalised rotationally symmetric lobes conserve energy, so it should be 1.

**At random directions, as a renderer reads** (issue #16: a shader reads between texel centres,
where a texel-centre check cannot see the interpolation of a sharp level).  ``directions``
directions uniform on the sphere, drawn once per report from their own stream of ``seed``
(:data:`DIRECTION_STREAM`: the texel sample above is drawn exactly as without them), the same
directions for every output.  Each output is looked up there as the runtime shader looks it up
(:mod:`satbake.geometry.sampling`): dual-paraboloid files bilinearly per face with the shader's
seam blend (``eps = 2 SEAM_TEXELS / N`` of that output), cube files with GL's seamless bilinear
cube filtering.  The reference is the same ground truth at exactly those directions (lobes and
irradiance; level r = 0: the footprint average of a texel of that output centred on the
direction, on its face).  Per direction the error is::

    |got - truth|_1 / max(|truth|_1, FLOOR * mean over the directions of |truth|_1)

(the floor keeps a relative figure meaningful on the dark side of a sun, where ``truth`` is
~0); reported as ``dir_mean``, ``dir_p99``, ``dir_max``.  :data:`GOALS` are issue #16's: every
GGX level with r > 0 within 3 % mean and 10 % max, irradiance within 1 % mean and 3 % max.
Level r = 0 and Phong levels have no goal (``goal_mean`` null): level 0 is the unfiltered face,
whose error between texel centres is the interpolation of the probe's own detail, not a
prefilter's error.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from satbake.check import groundtruth as gt
from satbake.errors import ProbeError
from satbake.formats.exr import read_exr_parts
from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.geometry import sampling
from satbake.geometry.cube import CUBE_FACE_NAMES
from satbake.manifest import read_manifest
from satbake.pipeline.cache import input_sha256
from satbake.pipeline.flow import load
from satbake.prefilter.lobes import Lobe, ignore_underflow
from satbake.runtime.spec import SEAM_TEXELS
from satbake.settings import Settings

__all__ = ["GOALS", "Check", "direction_error", "format_report", "verify"]

FOOTPRINT_SAMPLES = 12  # per texel axis, bilinear reads (supersampled bakes)
EXACT_FOOTPRINT_SAMPLES = 64  # per texel axis, pixel reads (exact-footprint bakes)
REFINE_ABOVE, REFINED_SAMPLES = 2e-3, 256  # texels checked again, finer (_refined)
DIRECTIONS = 512  # random directions per report (all outputs), the CLI's --directions default
DIRECTION_STREAM = 16  # the directions' generator: default_rng([DIRECTION_STREAM, seed])
FLOOR = 0.05  # the error's denominator is at least FLOOR x the mean |truth|_1 of the output
GOALS = {"ggx": (0.03, 0.10), "irradiance": (0.01, 0.03)}  # (mean, max) at random directions


@dataclass(frozen=True)
class Check:
    """One line of the verify report."""

    role: str
    layout: str
    path: str
    method: str
    lobe: str
    level: int | None
    roughness: float | None
    size: int
    samples: int
    mean: float
    p99: float
    max: float
    energy_ratio: float
    dir_samples: int = 0  # random directions (0: not checked)
    dir_mean: float | None = None
    dir_p99: float | None = None
    dir_max: float | None = None
    goal_mean: float | None = None  # GOALS for this output, None where it has none
    goal_max: float | None = None
    within_goals: bool | None = None  # None: no goal (or no directions)


def _relative(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    den = np.abs(ref).sum(axis=-1)
    err = np.abs(est - ref).sum(axis=-1)
    return np.asarray(err / np.maximum(den, 1e-300))


def direction_error(got: np.ndarray, truth: np.ndarray, floor: float = FLOOR) -> np.ndarray:
    """Per direction ``|got - truth|_1 / max(|truth|_1, floor * mean(|truth|_1))`` (L1 over the
    channels, the mean over all the rows of ``truth``: one output's directions)."""
    size = np.abs(truth).sum(axis=-1)
    den = np.maximum(size, floor * float(size.mean()))
    err = np.abs(got - truth).sum(axis=-1)
    return np.asarray(err / np.maximum(den, 1e-300))


def _goal(entry: dict[str, Any]) -> tuple[float, float] | None:
    if entry["role"] == "irradiance":
        return GOALS["irradiance"]
    if entry.get("lobe") == "ggx" and float(entry.get("roughness") or 0.0) > 0.0:
        return GOALS["ggx"]
    return None


def random_directions(count: int, seed: int) -> np.ndarray:
    """``count`` directions uniform on the sphere ``[count, 3]``, the report's own stream."""
    rng = np.random.default_rng([DIRECTION_STREAM, seed])
    d = rng.standard_normal((count, 3))
    return np.asarray(d / np.linalg.norm(d, axis=1, keepdims=True))


def _at_directions(
    entry: dict[str, Any],
    faces: dict[str, np.ndarray],
    dirs: np.ndarray,
    source: gt.SourceTexels,
    probe: Any,
    resampling: str,
    truths: dict[tuple[Any, ...], np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """(got, truth) ``[D, 3]`` of one output at ``dirs``: the renderer's lookup of its files and
    the ground truth there (shared between layouts through ``truths``, except level 0, whose
    reference is a texel of this output)."""
    size, padding = int(entry["size"]), int(entry.get("padding", 0))
    dual = entry["layout"] == "dual-paraboloid"
    if dual:
        stack = np.stack([faces[n] for n in pb.FACE_NAMES])
        got = sampling.dual_paraboloid_lookup(stack, padding, dirs, 2.0 * SEAM_TEXELS / size)
    else:
        got = sampling.cube_lookup(np.stack([faces[n] for n in CUBE_FACE_NAMES]), dirs)
    delta = entry["role"] == "chain" and Lobe(entry["lobe"], float(entry["roughness"])).is_delta
    if not delta:
        key = (entry["role"], entry.get("lobe"), entry.get("roughness"))
        if key not in truths:
            truths[key] = _reference(entry, source, probe, dirs, None, None, resampling)
        return got, truths[key]
    if dual:
        face, s, t = pb.dir_to_face(dirs)
        dp = (s, t, face)
        return got, _reference(entry, source, probe, dirs, dp, None, resampling)
    face, x, y = proj.dir_to_cube(dirs, size)  # a texel-sized footprint centred on (x, y)
    cube = (face, y - 0.5, x - 0.5)
    return got, _reference(entry, source, probe, dirs, None, cube, resampling)


def _groups(manifest: dict[str, Any]) -> list[list[dict[str, Any]]]:
    """Manifest entries of chain / irradiance outputs grouped by file (one group per check)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for entry in manifest["files"]:
        if entry["role"] in ("chain", "irradiance"):
            groups.setdefault(entry["path"], []).append(entry)
    return list(groups.values())


def _read(folder: Path, entries: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """The faces of one output file; a file that is unreadable, lacks a face the manifest lists
    or one of the wrong shape is a :class:`~satbake.errors.ProbeError` naming it (exit 3)."""
    path = folder / entries[0]["path"]
    try:
        parts = read_exr_parts(path)
    except Exception as exc:  # OpenEXR raises bare exceptions of several kinds on a bad file
        raise ProbeError(path, f"cannot read this output: {_one_line(exc)}") from None
    entry = entries[0]
    size, padding = int(entry["size"]), int(entry.get("padding", 0))
    dual = entry["layout"] == "dual-paraboloid"
    side = size + 2 * padding if dual else size
    faces: dict[str, np.ndarray] = {}
    for e in entries:
        if e["part"] not in parts:
            raise ProbeError(path, f"damaged: no part {e['part']!r} (it has {sorted(parts)})")
        faces[e["face"]] = np.asarray(parts[e["part"]][0], dtype=np.float64)
        if faces[e["face"]].shape != (side, side, 3):
            shape = "x".join(map(str, faces[e["face"]].shape))
            raise ProbeError(path, f"damaged: part {e['part']!r} is {shape}, not {side}x{side}x3")
    missing = [n for n in (pb.FACE_NAMES if dual else CUBE_FACE_NAMES) if n not in faces]
    if missing:
        raise ProbeError(path, f"damaged: the manifest lists no {', '.join(missing)} face")
    return faces


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _dp_sample(
    size: int, padding: int, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(face, row, col) of ``count`` texels with centre r <= 1 + 1 / N, uniform over texels."""
    c = pb.coordinates(size, padding)
    t, s = np.meshgrid(c, c, indexing="ij")
    rows, cols = np.nonzero(np.hypot(s, t) <= 1.0 + 1.0 / size)
    pick = rng.integers(0, 2 * rows.size, count)
    return pick % 2, rows[pick // 2], cols[pick // 2]


def _dp_energy(faces: dict[str, np.ndarray], size: int, padding: int) -> np.ndarray:
    disc = pb.disc_solid_angles(size, padding)
    return np.asarray(sum(np.einsum("ji,jic->c", disc, faces[n]) for n in pb.FACE_NAMES))


def _cube_energy(faces: dict[str, np.ndarray], size: int) -> np.ndarray:
    omega = proj.cube_texel_solid_angles(size)
    return np.asarray(sum(np.einsum("ji,jic->c", omega, faces[n]) for n in CUBE_FACE_NAMES))


def _cube_footprint(
    probe: Any, face: np.ndarray, row: np.ndarray, col: np.ndarray, size: int, k: int
) -> np.ndarray:
    """Solid-angle-weighted mean of ``probe.lookup`` over cube texels (k x k sub-samples)."""
    off = (np.arange(k) + 0.5) / k
    oy, ox = np.meshgrid(off, off, indexing="ij")
    x = col[:, None] + ox.ravel()[None, :]
    y = row[:, None] + oy.ravel()[None, :]
    dirs = proj.cube_to_dir(face[:, None], x, y, size)
    u, v = 2.0 * x / size - 1.0, 2.0 * y / size - 1.0
    weight = (1.0 + u * u + v * v) ** -1.5
    values = probe.lookup(dirs)
    return np.asarray(np.einsum("qk,qkc->qc", weight, values) / weight.sum(axis=1)[:, None])


def _reference(
    entry: dict[str, Any],
    source: gt.SourceTexels,
    probe: Any,
    dirs: np.ndarray,
    dp: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    cube: tuple[np.ndarray, ...] | None,
    resampling: str,
) -> np.ndarray:
    if entry["role"] == "irradiance":
        return gt.irradiance(source, dirs) / math.pi
    lobe = Lobe(entry["lobe"], float(entry["roughness"]))
    if not lobe.is_delta:
        return gt.prefiltered(source, dirs, lobe)
    if resampling == "exact-footprints":
        return _footprints(
            gt.PixelReader(probe), int(entry["size"]), EXACT_FOOTPRINT_SAMPLES, dp, cube
        )
    return _footprints(probe, int(entry["size"]), FOOTPRINT_SAMPLES, dp, cube)


def _footprints(
    reader: Any,
    size: int,
    k: int,
    dp: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    cube: tuple[np.ndarray, ...] | None,
) -> np.ndarray:
    """Footprint averages ``[T, 3]`` of ``reader`` over the sampled texels (``dp``: s, t, face of
    dual-paraboloid texels; else ``cube``: face, row, column), ``k x k`` sub-samples each."""
    if dp is not None:
        s, t, face = dp
        out = np.empty((face.size, 3))
        for f in (pb.FRONT, pb.BACK):
            sel = face == f
            out[sel] = gt.footprint_average(reader, f, s[sel], t[sel], 2.0 / size, k)
        return out
    assert cube is not None
    return _cube_footprint(reader, cube[0], cube[1], cube[2], size, k)


def _refined(
    err: np.ndarray,
    est: np.ndarray,
    entry: dict[str, Any],
    probe: Any,
    dp: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    cube: tuple[np.ndarray, ...] | None,
) -> np.ndarray:
    """Level 0 of an exact-footprint bake: texels off by over REFINE_ABOVE against the 64 x 64
    reference are checked again at REFINED_SAMPLES per axis (a pixel-read quadrature's error
    shrinks as 1 / samples where a sharp pixel edge crosses the texel; on the warehouse probe's
    1e4-contrast edges 64 x 64 leaves up to 17 %, 256 x 256 about 0.2 %, 512 x 512 0.1 %), so
    the report gives the bake's error, not the reference's."""
    worse = np.nonzero(err > REFINE_ABOVE)[0]
    if not worse.size:
        return err
    picked_dp = None if dp is None else (dp[0][worse], dp[1][worse], dp[2][worse])
    picked_cube = None if cube is None else tuple(a[worse] for a in cube)
    ref = _footprints(
        gt.PixelReader(probe), int(entry["size"]), REFINED_SAMPLES, picked_dp, picked_cube
    )
    out = err.copy()
    out[worse] = _relative(est[worse], ref)
    return out


@ignore_underflow
def verify(
    out_dir: str | Path,
    samples: int = 256,
    seed: int = 0,
    probe_path: str | Path | None = None,
    allow_changed_source: bool = False,
    directions: int = DIRECTIONS,
) -> dict[str, Any]:
    """Check every chain / irradiance output of the bake in ``out_dir``; JSON-ready report:
    ``samples`` texel centres per output, and ``directions`` random directions (0: none).

    The source's sha256 is checked against the manifest's ``input.sha256`` first: a source that
    changed since the bake is a :class:`~satbake.errors.ProbeError` (exit 3), since every error
    figure against it would be meaningless, unless ``allow_changed_source``."""

    start = time.perf_counter()
    folder = Path(out_dir)
    manifest = read_manifest(folder)
    settings = Settings.from_mapping(  # "extra": an always-empty field of bakes before 2026-12-21
        {k: v for k, v in manifest["settings"].items() if k != "extra"}
    )
    path = Path(probe_path) if probe_path is not None else Path(manifest["input"]["path"])
    if not path.is_absolute() and not path.exists() and (folder / path).exists():
        path = folder / path
    recorded = manifest.get("input", {}).get("sha256")
    if recorded and not allow_changed_source:
        try:
            actual = input_sha256(path)
        except OSError:
            actual = None  # missing or not a regular file: load() below names it (exit 3)
        if actual is not None and actual != recorded:
            raise ProbeError(
                path,
                f"changed since the bake (sha256 {actual[:12]}, the manifest has "
                f"{str(recorded)[:12]}); verify needs the bake's source "
                "(--allow-changed-source to check anyway)",
            )
    probe = load(path, settings)
    source = gt.source_texels(probe)
    source_energy = source.solid_angle @ source.radiance
    rng = np.random.default_rng(seed)
    resampling = str(manifest.get("resampling", "supersampled"))  # (older manifests: supersampled)
    dir_sample = random_directions(directions, seed) if directions > 0 else None
    truths: dict[tuple[Any, ...], np.ndarray] = {}
    checks: list[Check] = []
    for entries in _groups(manifest):
        entry = entries[0]
        faces = _read(folder, entries)
        size = int(entry["size"])
        padding = int(entry.get("padding", 0))
        dp = cube = None
        if entry["layout"] == "dual-paraboloid":
            face, row, col = _dp_sample(size, padding, samples, rng)
            c = pb.coordinates(size, padding)
            s, t = c[col], c[row]
            dirs = pb.face_to_dir(face, s, t)
            est = np.stack(
                [faces[pb.FACE_NAMES[f]][j, i] for f, j, i in zip(face, row, col, strict=True)]
            )
            energy = _dp_energy(faces, size, padding)
            dp = (s, t, face)
        else:
            face = rng.integers(0, 6, samples)
            row = rng.integers(0, size, samples)
            col = rng.integers(0, size, samples)
            dirs = proj.cube_to_dir(face, col + 0.5, row + 0.5, size)
            est = np.stack(
                [faces[CUBE_FACE_NAMES[f]][j, i] for f, j, i in zip(face, row, col, strict=True)]
            )
            energy = _cube_energy(faces, size)
            cube = (face, row, col)
        ref = _reference(entry, source, probe, dirs, dp, cube, resampling)
        err = _relative(est, ref)
        if resampling == "exact-footprints" and entry["role"] == "chain" and not entry["roughness"]:
            err = _refined(err, est, entry, probe, dp, cube)
        at_dirs: dict[str, Any] = {}
        goal = _goal(entry)
        if dir_sample is not None:
            got, truth = _at_directions(entry, faces, dir_sample, source, probe, resampling, truths)
            derr = direction_error(got, truth)
            at_dirs = {
                "dir_samples": int(derr.size),
                "dir_mean": float(derr.mean()),
                "dir_p99": float(np.quantile(derr, 0.99)),
                "dir_max": float(derr.max()),
            }
            if goal is not None:
                at_dirs["within_goals"] = bool(
                    at_dirs["dir_mean"] <= goal[0] and at_dirs["dir_max"] <= goal[1]
                )
        checks.append(
            Check(
                role=entry["role"],
                layout=entry["layout"],
                path=entry["path"],
                method=str(entry.get("method", "")),
                lobe=str(entry.get("lobe", "cosine")),
                level=entry.get("level"),
                roughness=entry.get("roughness"),
                size=size,
                samples=int(err.size),
                mean=float(err.mean()),
                p99=float(np.quantile(err, 0.99)),
                max=float(err.max()),
                energy_ratio=float(np.sum(energy) / np.sum(source_energy)),
                goal_mean=None if goal is None else goal[0],
                goal_max=None if goal is None else goal[1],
                **at_dirs,
            )
        )
    checks.sort(key=lambda c: (c.role, c.layout, c.level if c.level is not None else -1))
    judged = [c.within_goals for c in checks if c.within_goals is not None]
    return {
        "out_dir": str(folder),
        "probe": str(path),
        "samples": samples,
        "seed": seed,
        "directions": max(int(directions), 0),
        "goals": {name: {"mean": m, "max": x} for name, (m, x) in GOALS.items()},
        "within_goals": all(judged) if judged else None,
        "source_mean_radiance": [float(v) for v in source_energy / (4.0 * math.pi)],
        "checks": [asdict(c) for c in checks],
        "seconds": round(time.perf_counter() - start, 3),
    }


def _level_columns(check: dict[str, Any]) -> tuple[str, str]:
    """The report's level and roughness columns of a check (blank for irradiance)."""
    level = "" if check["level"] is None else str(check["level"])
    rough = "" if check["roughness"] is None else f"{check['roughness']:.3f}"
    return level, rough


def format_report(report: dict[str, Any]) -> str:
    """The human-readable table ``satbake verify`` prints."""
    lines = [
        f"verify {report['out_dir']}  (probe {report['probe']}, {report['samples']} texels per "
        f"output, seed {report['seed']})",
        f"{'output':<10} {'layout':<16} {'lobe':<7} {'level':>5} {'rough':>6} {'method':<11} "
        f"{'size':>5} {'mean':>8} {'p99':>8} {'max':>8} {'energy':>8}",
    ]
    for c in report["checks"]:
        level, rough = _level_columns(c)
        lines.append(
            f"{c['role']:<10} {c['layout']:<16} {c['lobe']:<7} {level:>5} {rough:>6} "
            f"{c['method']:<11} {c['size']:>5} {100 * c['mean']:>7.3f}% {100 * c['p99']:>7.3f}% "
            f"{100 * c['max']:>7.3f}% {c['energy_ratio']:>8.5f}"
        )
    if report.get("directions"):
        lines += [
            "",
            f"at {report['directions']} random directions (seed {report['seed']}), read as a "
            "renderer reads: bilinear + seam blend (dual-paraboloid), seamless bilinear (cube); "
            f"error floor {FLOOR:g} x mean",
            f"{'output':<10} {'layout':<16} {'lobe':<7} {'level':>5} {'rough':>6} "
            f"{'mean':>8} {'p99':>8} {'max':>8}  {'goal (mean / max)':<17} {'':<6}",
        ]
        for c in report["checks"]:
            level, rough = _level_columns(c)
            if c.get("goal_mean") is None:
                goal, verdict = "-", ""
            else:
                goal = f"{100 * c['goal_mean']:g}% / {100 * c['goal_max']:g}%"
                verdict = "ok" if c["within_goals"] else "ABOVE"
            lines.append(
                f"{c['role']:<10} {c['layout']:<16} {c['lobe']:<7} {level:>5} {rough:>6} "
                f"{100 * c['dir_mean']:>7.3f}% {100 * c['dir_p99']:>7.3f}% "
                f"{100 * c['dir_max']:>7.3f}%  {goal:<17} {verdict:<6}".rstrip()
            )
    lines.append(f"({report['seconds']:.1f} s)")
    return "\n".join(lines)
