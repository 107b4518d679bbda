"""``satbake verify`` at random directions (issue #16, items 3 and 5): the hard probes, the
goals and their exit code, determinism.

The hard probes (``tests/helpers/hard_probes.py``) are baked once each at default settings but
32-texel faces (so the module stays within a few seconds a probe); the tests assert only what
must hold today: every output checked at every direction, finite figures, the texel-centre
figures the same with and without the direction check.  How far each probe is from the goals
is measured by ``bench/direction_accuracy.py`` and recorded in docs/accuracy.md, the baseline
for the accuracy work of #16.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from satbake_cli import main

from satbake.check.verify import DIRECTIONS, GOALS, format_report, verify
from satbake.errors import ExitCode
from satbake.pipeline.flow import bake
from tests.helpers.hard_probes import HARD_PROBES, write_hard_probes
from tests.helpers.probes import write_image

FACE_SIZE = 32  # small: the bakes take ~0.2 s each; the defaults otherwise
TEXEL_FIGURES = ("samples", "mean", "p99", "max", "energy_ratio")


@pytest.fixture(scope="module")
def hard_bakes(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    folder = tmp_path_factory.mktemp("hard")
    out = {}
    for name, probe in write_hard_probes(folder / "probes").items():
        bake(probe, folder / name, face_size=FACE_SIZE, backend="cpu")
        out[name] = (probe, folder / name)
    return out


@pytest.fixture(scope="module")
def constant_bake(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("grey")
    probe = write_image(folder / "grey.exr", np.full((32, 64, 3), 0.625, np.float32))
    bake(probe, folder / "out", face_size=FACE_SIZE, backend="cpu")
    return probe, folder / "out"


@pytest.mark.parametrize("name", sorted(HARD_PROBES))
def test_hard_probe_every_output_is_checked_at_every_direction(hard_bakes, name):
    """Every chain level (6, both layouts) and irradiance output (both layouts) gets the
    direction figures over all 512 directions, finite; the GGX levels r > 0 and the irradiance
    carry their goals; the texel-centre figures are those of a run without directions."""
    probe, out = hard_bakes[name]
    report = verify(out, samples=32, seed=0, probe_path=probe)
    plain = verify(out, samples=32, seed=0, probe_path=probe, directions=0)
    checks = report["checks"]
    assert len(checks) == 6 * 2 + 2
    assert report["directions"] == DIRECTIONS == 512
    for c, p in zip(checks, plain["checks"], strict=True):
        assert (c["role"], c["layout"], c["level"]) == (p["role"], p["layout"], p["level"])
        assert all(c[k] == p[k] for k in TEXEL_FIGURES), (c, p)
        assert p["dir_samples"] == 0 and p["dir_mean"] is None
        assert c["dir_samples"] == 512
        figures = (c["dir_mean"], c["dir_p99"], c["dir_max"])
        assert all(math.isfinite(v) and v >= 0 for v in figures), c
        assert c["dir_p99"] <= c["dir_max"] and c["dir_mean"] <= c["dir_max"]  # (a heavy tail
        # puts the mean above the p99: one light in a few directions)
        goal = None
        if c["role"] == "irradiance":
            goal = GOALS["irradiance"]
        elif c["roughness"] > 0:
            goal = GOALS["ggx"]
        assert (c["goal_mean"], c["goal_max"]) == (goal or (None, None))
        if goal is None:
            assert c["within_goals"] is None
        else:
            expected = c["dir_mean"] <= goal[0] and c["dir_max"] <= goal[1]
            assert c["within_goals"] is expected
    assert report["within_goals"] is all(
        c["within_goals"] for c in checks if c["within_goals"] is not None
    )


def test_goals_exit_code_on_a_bake_that_misses(hard_bakes, capsys):
    """One 1e6 texel on 32-texel faces misses the goals (irradiance max ~1.5, far above 3 %):
    ``--goals`` exits NOT_ACCURATE (8), not 1; the JSON report says which checks."""
    probe, out = hard_bakes["hot_texel"]
    args = ["verify", str(out), "--probe", str(probe), "--samples", "8", "--goals"]
    assert ExitCode.NOT_ACCURATE == 8
    assert main([*args, "--json"]) == ExitCode.NOT_ACCURATE
    report = json.loads(capsys.readouterr().out)
    assert report["within_goals"] is False
    missed = [c for c in report["checks"] if c["within_goals"] is False]
    assert any(c["role"] == "irradiance" for c in missed)
    assert main(args) == ExitCode.NOT_ACCURATE
    text = capsys.readouterr().out
    assert "random directions" in text and "ABOVE" in text
    assert main([*args, "--directions", "0"]) == ExitCode.USAGE
    capsys.readouterr()


def test_goals_hold_on_a_constant_probe(constant_bake, capsys):
    """A constant probe: every output is the constant, so every check meets its goal (exit 0);
    the same bake with ``--fail-above 0`` exits 8, the one accuracy exit code."""
    probe, out = constant_bake
    base = ["verify", str(out), "--probe", str(probe), "--samples", "16"]
    assert main([*base, "--goals", "--json"]) == ExitCode.OK
    report = json.loads(capsys.readouterr().out)
    assert report["within_goals"] is True
    # chain levels: float32 files of the constant (2^-24 relative); the reference divides the
    # same quadrature by itself, so a constant comes back exactly
    assert max(c["dir_max"] for c in report["checks"] if c["role"] == "chain") < 1e-5
    # irradiance: the reference's midpoint rule over the 64 x 32 source texels is off by itself
    # (E of a constant measured within 9.9e-4 of pi L; 3.0e-5 at 256 x 128, falling as h^2)
    assert max(c["dir_max"] for c in report["checks"] if c["role"] == "irradiance") < 2e-3
    assert main([*base, "--fail-above", "0"]) == ExitCode.NOT_ACCURATE
    capsys.readouterr()


def test_direction_check_is_seeded(hard_bakes):
    """The same seed gives the same report; another seed other directions (other figures)."""
    probe, out = hard_bakes["sun_10deg"]
    a = verify(out, samples=8, seed=5, probe_path=probe, directions=128)["checks"]
    b = verify(out, samples=8, seed=5, probe_path=probe, directions=128)["checks"]
    c = verify(out, samples=8, seed=6, probe_path=probe, directions=128)["checks"]
    assert a == b
    assert [x["dir_mean"] for x in a] != [x["dir_mean"] for x in c]


def test_text_report_shows_the_direction_table(hard_bakes):
    probe, out = hard_bakes["seam_lamp"]
    report = verify(out, samples=8, seed=0, probe_path=probe, directions=64)
    text = format_report(report)
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if "random directions" in line)
    table = lines[start + 2 : start + 2 + len(report["checks"])]
    assert len(table) == 14 and all("%" in line for line in table)
    assert "3% / 10%" in text and "1% / 3%" in text
