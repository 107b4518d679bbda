"""End to end: bake chains + irradiance + SH, the manifest entries, and ``satbake verify``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from satbake.check.verify import format_report, verify
from satbake.errors import ExitCode
from satbake.formats.exr import read_exr_parts
from satbake.manifest import entries, read_manifest
from satbake.pipeline.flow import bake
from tests.helpers.array_probes import sky_probe

SETTINGS = {"face_size": 64, "levels": 3, "backend": "cpu", "exr_compression": "none"}


def _write_probe(path: Path) -> Path:
    import OpenImageIO as oiio

    pixels = sky_probe(64).pixels
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 3, oiio.FLOAT)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None
    out.open(str(path), spec)
    out.write_image(pixels)
    out.close()
    return path


@pytest.fixture(scope="module")
def baked(tmp_path_factory) -> tuple[Path, Path, dict]:
    folder = tmp_path_factory.mktemp("verify")
    probe = _write_probe(folder / "sky.exr")
    out = folder / "out"
    manifest = bake(probe, out, **SETTINGS)
    return probe, out, manifest


def test_manifest_lists_chains_irradiance_and_sh(baked):
    """role chain: layout, lobe, roughness, face, path per part; irradiance: method, layout,
    path; sh: path.  Every listed part exists with the listed shape."""
    _, out, _ = baked
    manifest = read_manifest(out)
    chain = entries(manifest, "chain")
    assert {e["layout"] for e in chain} == {"dual-paraboloid", "cube"}
    assert sorted({e["roughness"] for e in chain}) == [0.0, 0.5, 1.0]
    dp = entries(manifest, "chain", layout="dual-paraboloid", level=1)
    assert sorted(e["face"] for e in dp) == ["back", "front"]
    assert all(e["lobe"] == "ggx" and e["padding"] == 1 for e in dp)
    assert len(entries(manifest, "chain", layout="cube", level=1)) == 6
    irr = entries(manifest, "irradiance")
    assert {(e["method"], e["layout"]) for e in irr} == {
        ("brute", "dual-paraboloid"),
        ("brute", "cube"),
    }
    assert [e["path"] for e in entries(manifest, "sh")] == ["sh.json"]
    for entry in chain + irr:
        data, attrs = read_exr_parts(out / entry["path"])[entry["part"]]
        assert list(data.shape) == entry["shape"]
        assert attrs["face"] == entry["face"]
    sh = json.loads((out / "sh.json").read_text())
    assert np.array(sh["radiance"]).shape == (9, 3)
    assert "prefilter" in manifest and manifest["timings"]["chain"] > 0


def test_verify_reports_every_output(baked):
    """One check per chain level and layout and per irradiance layout; GGX chain mean error
    under 3 % per level (the issue's target; the shared probes give <= 0.6 %), irradiance mean
    under 1 %, energy ratios within 1 %."""
    probe, out, _ = baked
    report = verify(out, samples=64, seed=3, probe_path=probe)
    checks = report["checks"]
    assert len(checks) == 3 * 2 + 2
    for c in checks:
        assert c["samples"] == 64
        assert abs(c["energy_ratio"] - 1) < 0.01, c
        limit = 0.03 if c["role"] == "chain" else 0.01
        assert c["mean"] < limit, c
    assert "irradiance" in format_report(report)


def test_verify_is_seeded(baked):
    probe, out, _ = baked
    a = verify(out, samples=16, seed=5, probe_path=probe)["checks"]
    b = verify(out, samples=16, seed=5, probe_path=probe)["checks"]
    assert a == b


def test_verify_cli_json(baked, capsys):
    from satbake_cli import main

    probe, out, _ = baked
    assert main(["verify", str(out), "--samples", "8", "--json", "--probe", str(probe)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {c["role"] for c in report["checks"]} == {"chain", "irradiance"}
    assert (
        main(["verify", str(out), "--samples", "8", "--probe", str(probe), "--fail-above", "0"])
        == ExitCode.NOT_ACCURATE
    )
    assert main(["verify", str(out.parent / "missing")]) != 0


def test_bake_flags_reach_the_settings(tmp_path):
    """--lobe / --roughness / --chain-layouts / --diffuse-method land in the manifest."""
    from satbake_cli import main

    probe = _write_probe(tmp_path / "sky.exr")
    code = main(
        [
            "bake",
            str(probe),
            "-o",
            str(tmp_path / "o"),
            "--face-size",
            "32",
            "--lobe",
            "phong",
            "--roughness",
            "0,0.6",
            "--chain-layouts",
            "cube",
            "--diffuse-method",
            "sh9+lights",
            "--backend",
            "cpu",
            "--no-cache",
            "-q",
        ]
    )
    assert code == 0
    manifest = read_manifest(tmp_path / "o" / "sky")
    chain = entries(manifest, "chain")
    assert {e["layout"] for e in chain} == {"cube"}
    assert {e["lobe"] for e in chain} == {"phong"}
    assert sorted({e["roughness"] for e in chain}) == [0.0, 0.6]
    assert {e["method"] for e in entries(manifest, "irradiance")} == {"sh9+lights"}


def test_cube_only_chain_bake_on_working_faces_meets_the_targets(tmp_path):
    """A cube-only chain bake resamples the probe at twice its finest filtered level
    (chain.working_face_size), not at N: the manifest says so and every cube level still meets
    the 3 % chain target (a sunny sky, GGX r = 0..1), energy within 1 %."""
    probe = _write_probe(tmp_path / "sky.exr")
    out = tmp_path / "out"
    manifest = bake(
        probe,
        out,
        face_size=512,
        levels=6,
        backend="cpu",
        outputs=("chain",),
        chain_layouts=("cube",),
        quality="draft",
        exr_compression="none",
    )
    assert manifest["face_size"] == 512
    assert manifest["working_face_size"] == 256  # 2 x the draft r = 0.2 level's 128 texels
    checks = verify(out, samples=64, seed=1, probe_path=probe)["checks"]
    assert len(checks) == 6 and {c["layout"] for c in checks} == {"cube"}
    for c in checks:
        assert abs(c["energy_ratio"] - 1) < 0.01, c
        assert c["mean"] < 0.03, c
