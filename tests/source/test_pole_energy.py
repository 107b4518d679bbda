"""Issue #14 [hardening] item 1: energy at the poles (satbake.source.resample: exact footprints)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from satbake.manifest import read_manifest


def _e1_probe(path: Path, sun_rows: slice | None, background: float, sun: float) -> Path:
    """The issue's probes: 256 x 128, a 3 x 3 sun in the given rows (or one texel in row 0)."""
    from tests.helpers.probes import write_image

    pixels = np.full((128, 256, 3), background, np.float32)
    if sun_rows is None:
        pixels[0, 17] = sun
    else:
        pixels[sun_rows, 100:103] = sun
    return write_image(path, pixels)


def _e1_source_energy(path: Path) -> np.ndarray:
    from satbake.source.probe import load_probe

    return np.asarray(load_probe(path).mean_radiance()) * 4.0 * math.pi


@pytest.mark.parametrize(
    ("name", "rows", "background", "sun"),
    [
        ("noon-sun-rows-0-2", slice(0, 3), 0.01, 5e4),
        ("sun-rows-40-42", slice(40, 43), 0.01, 5e4),
        ("one-texel-in-row-0", None, 1.0, 1e5),
        ("south-pole-rows-125-127", slice(125, 128), 0.01, 5e4),
    ],
)
def test_e1_a_sun_at_the_pole_keeps_its_energy_at_default_settings(
    tmp_path, name, rows, background, sun
):
    """#14.1: the installed CLI at default settings, then ``satbake verify``: the faces hold the
    source's energy (0.5 %: exact footprints keep it to the polygon bound, 2.7e-3, and this sun is
    far from the horizon), every chain level and the irradiance keep it (verify's energy ratio,
    0.5 %: normalised lobes conserve energy), and level 0 is the exact footprint mean (verify's
    64 x 64 pixel-read reference, 1e-4).  Was: faces 48-54 %, verify energy 0.499."""
    probe = _e1_probe(tmp_path / f"{name}.exr", rows, background, sun)
    out = tmp_path / "out"
    exe = Path(sys.executable).with_name("satbake")
    run = subprocess.run(
        [str(exe), "bake", str(probe), "-o", str(out), "--no-config", "--backend", "cpu",
         "--outputs", "chain,irradiance,faces"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    folder = out / name
    from satbake.formats.exr import read_exr_parts
    from satbake.geometry import paraboloid as pb

    manifest = read_manifest(folder)
    assert manifest["resampling"] == "exact-footprints"
    faces = [e for e in manifest["files"] if e["role"] == "face"]
    assert sorted(e["face"] for e in faces) == ["back", "front"]
    parts = read_exr_parts(folder / faces[0]["path"])
    disc = pb.disc_solid_angles(manifest["face_size"], manifest["padding"])
    energy = sum(
        np.einsum("ji,jic->c", disc, np.asarray(parts[e["part"]][0], np.float64)) for e in faces
    )
    source = _e1_source_energy(probe)
    assert np.all(np.abs(energy / source - 1.0) <= 0.005), energy / source

    report = subprocess.run(
        [str(exe), "verify", str(folder), "--json"], capture_output=True, text=True, timeout=120
    )
    assert report.returncode == 0, report.stderr
    checks = json.loads(report.stdout)["checks"]
    assert checks
    for check in checks:
        assert abs(check["energy_ratio"] - 1.0) <= 0.005, check
        if check["level"] == 0:
            assert check["mean"] <= 1e-4, check
