"""The ``satbake`` command end to end: bake, info, doctor, exit codes, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from satbake_cli import main

from satbake.errors import EXIT_CODES_HELP, ExitCode
from satbake.formats.exr import read_exr_parts
from satbake.manifest import entries, read_manifest
from satbake.sat import tables as sat
from tests.helpers.paths import EXAMPLE_PROBE, ROOT, shared_probes


def _write_equirect(path, image):
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(image.shape[1], image.shape[0], image.shape[2], oiio.FLOAT)
    assert out.open(str(path), spec), oiio.geterror()
    out.write_image(np.ascontiguousarray(image, dtype=np.float32))
    out.close()


def _table_from_files(folder, entry):
    """Rebuild a SatTable from the EXR part and the manifest entry alone (what an engine does)."""
    data, _ = read_exr_parts(folder / entry["path"])[entry["part"]]
    plan = sat.EncodingPlan(
        entry["encoding"],
        entry["order"],
        np.array(entry["offset"]),
        np.array(entry["step"]) if "step" in entry else None,
        np.array(entry["offset_q"], dtype=np.int64) if "offset_q" in entry else None,
        entry.get("bits", 0),
        entry["max_width"],
    )
    return sat.SatTable(data, plan)


@pytest.mark.parametrize("probe", shared_probes(), ids=lambda p: p.stem)
def test_bake_shared_probe_writes_decodable_faces_tables_and_manifest(tmp_path, probe, capsys):
    code = main(
        [
            "bake",
            str(probe),
            "-o",
            str(tmp_path),
            "--face-size",
            "64",
            "--orders",
            "1,2,3",
            "--backend",
            "cpu",
            "--json",
        ]
    )
    assert code == ExitCode.OK
    summary = json.loads(capsys.readouterr().out)
    assert summary["results"][0]["ok"]
    folder = tmp_path / probe.stem
    manifest = read_manifest(folder)
    for key in (
        "satbake_version",
        "input",
        "convention",
        "working_space",
        "face_size",
        "padding",
        "files",
        "skipped",
        "timings",
    ):
        assert key in manifest
    assert manifest["convention"] == "satbake-dp-y/1" and manifest["face_size"] == 64
    assert len(manifest["input"]["sha256"]) == 64
    faces = read_exr_parts(folder / "faces.exr")
    assert set(faces) == {"front", "back"}
    for entry in entries(manifest, "sat"):
        assert entry["encoding"] == "wrap" and len(entry["offset"]) == 3
        table = _table_from_files(folder, entry)
        image = faces[entry["face"]][0]
        width = 5
        got, ref = table.filter(width), sat.direct_filter(image, entry["order"], width)
        ok = ~np.isnan(ref)
        # Tolerance: the wrap encoding's bound step / 2 (+ float64 decode), docs/encodings.md.
        bound = table.error_bound(width)[ok]
        assert np.all(np.abs(got[ok] - ref[ok]) <= bound), entry


def test_bake_is_reproducible_byte_for_byte_on_the_cpu(tmp_path):
    args = [str(EXAMPLE_PROBE), "--face-size", "32", "--orders", "2", "--backend", "cpu", "-q"]
    assert main(["bake", *args, "-o", str(tmp_path / "a")]) == 0
    assert main(["bake", *args, "-o", str(tmp_path / "b")]) == 0
    for name in ("faces.exr", "sat_order2.exr"):
        a = (tmp_path / "a" / "courtyard" / name).read_bytes()
        assert a == (tmp_path / "b" / "courtyard" / name).read_bytes(), name


def test_bright_directions_land_where_the_convention_says(tmp_path):
    """An equirect probe lit only towards +X / +Y / -Z puts its light at the documented texels."""
    h, w = 64, 128
    j, i = np.mgrid[0:h, 0:w]
    theta, phi = np.pi * (j + 0.5) / h, 2 * np.pi * ((i + 0.5) / w - 0.5)
    d = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1)
    cases = {
        "px": ([1, 0, 0], 0, (1.0, 0.0)),
        "py": ([0, 1, 0], 0, (0.0, 0.0)),
        "nz": ([0, 0, -1], 0, (0.0, -1.0)),
        "ny": ([0, -1, 0], 1, (0.0, 0.0)),
    }
    for name, (axis, face, (s, t)) in cases.items():
        image = 100.0 * np.exp(40.0 * (d @ np.array(axis, float) - 1.0))[..., None]  # peaked
        _write_equirect(tmp_path / f"{name}.exr", np.repeat(image, 3, -1))
        assert (
            main(
                [
                    "bake",
                    str(tmp_path / f"{name}.exr"),
                    "-o",
                    str(tmp_path / "out"),
                    "--face-size",
                    "64",
                    "--outputs",
                    "faces",
                    "-q",
                ]
            )
            == 0
        )
        data, _ = read_exr_parts(tmp_path / "out" / name / "faces.exr")[("front", "back")[face]]
        manifest = read_manifest(tmp_path / "out" / name)
        n, p = manifest["face_size"], manifest["padding"]
        jj, ii = np.unravel_index(np.argmax(data[..., 0]), data.shape[:2])
        got_s, got_t = 2 * (ii - p + 0.5) / n - 1, 2 * (jj - p + 0.5) / n - 1
        # the peak texel is within one texel (2 / n) plus the equirect's own sampling of the peak
        assert abs(got_s - s) <= 3 / n and abs(got_t - t) <= 3 / n, (name, got_s, got_t)


def test_info_reports_format_projection_and_negatives(capsys):
    probe = next(p for p in shared_probes() if p.stem == "pmndrs_warehouse")
    assert main(["info", str(probe), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["projection"] == "equirect"
    assert info["negative_count"] == 2383


def test_doctor_lists_every_backend(capsys):
    code = main(["doctor", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert {b["name"] for b in report["backends"]} >= {"cpu", "gl", "cl"}
    assert report["auto"]["name"] in {"cpu", "gl", "cl"}  # what `--backend auto` opens here
    assert code == ExitCode.OK


def _bad_inputs(tmp_path):
    good = EXAMPLE_PROBE.read_bytes()
    cases = {
        "missing.exr": None,
        "empty.exr": b"",
        "truncated.exr": good[: len(good) // 2],
        "notes.exr": b"this is not an image\n" * 20,
    }
    paths = []
    for name, content in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        paths.append(path)
    nan = np.ones((32, 64, 3), np.float32)
    nan[3, 7] = np.nan
    _write_equirect(tmp_path / "nan.exr", nan)
    paths.append(tmp_path / "nan.exr")
    return paths


def test_every_bad_input_exits_3_with_one_line_naming_the_file_and_leaves_nothing(tmp_path, capsys):
    for path in _bad_inputs(tmp_path):
        out = tmp_path / "out"
        code = main(["bake", str(path), "-o", str(out), "--face-size", "16"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == ExitCode.BAD_INPUT, (path.name, err)
        assert len(err) == 1 and path.name in err[0] and err[0].startswith("satbake: error:"), err
        assert not out.exists(), f"{path.name}: output folder left behind"


def test_nan_probe_bakes_with_sanitize_and_reports_the_count(tmp_path):
    path = _bad_inputs(tmp_path)[-1]
    assert (
        main(
            ["bake", str(path), "-o", str(tmp_path / "o"), "--face-size", "16", "--sanitize", "-q"]
        )
        == 0
    )
    report = read_manifest(tmp_path / "o" / "nan")["input"]["report"]
    assert report["nonfinite_count"] == 3 and report["sanitized"]


def test_one_bad_probe_does_not_stop_the_others(tmp_path, capsys):
    bad = tmp_path / "empty.exr"
    bad.write_bytes(b"")
    code = main(
        [
            "bake",
            str(bad),
            str(EXAMPLE_PROBE),
            "-o",
            str(tmp_path / "o"),
            "--face-size",
            "16",
            "--json",
        ]
    )
    assert code == ExitCode.PARTIAL
    results = json.loads(capsys.readouterr().out)["results"]
    assert [r["ok"] for r in results] == [False, True]
    assert (tmp_path / "o" / "courtyard" / "manifest.json").exists()
    assert not (tmp_path / "o" / "empty").exists()


def test_usage_errors_exit_2(tmp_path, capsys):
    assert main(["bake", str(EXAMPLE_PROBE)]) == ExitCode.USAGE  # no -o
    assert (
        main(["bake", str(EXAMPLE_PROBE), "-o", str(tmp_path), "--orders", "4"]) == ExitCode.USAGE
    )
    assert "orders" in capsys.readouterr().err


def test_the_command_line_starts_without_numpy_and_ends_help_with_the_exit_codes(capsys):
    """Importing satbake_cli and building its parser load no numpy (`entry` sets numpy's
    huge-page variable first); every subcommand's help ends with the one exit-code table."""
    script = "import sys, satbake_cli; satbake_cli.build_parser(); print('numpy' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")])}
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert run.stdout.strip() == "False", run.stderr
    for command in ("bake", "watch", "shader", "verify"):
        assert main([command, "--help"]) == ExitCode.OK
        assert capsys.readouterr().out.rstrip().endswith(EXIT_CODES_HELP)


def test_white_furnace_through_the_whole_pipeline(tmp_path):
    """Constant probe -> constant faces -> every table filters back to the constant."""
    _write_equirect(tmp_path / "grey.exr", np.full((32, 64, 3), 0.625, np.float32))
    assert (
        main(
            [
                "bake",
                str(tmp_path / "grey.exr"),
                "-o",
                str(tmp_path / "o"),
                "--face-size",
                "32",
                "--orders",
                "1,2,3",
                "--backend",
                "cpu",
                "-q",
            ]
        )
        == 0
    )
    folder = tmp_path / "o" / "grey"
    manifest = read_manifest(folder)
    faces = read_exr_parts(folder / "faces.exr")
    assert all(np.all(data == np.float32(0.625)) for data, _ in faces.values())
    for entry in entries(manifest, "sat"):
        table = _table_from_files(folder, entry)
        for width in (1, 3, 4):
            got = table.filter(width)
            ok = ~np.isnan(got)
            # the offset is the constant itself: only the float64 decode remains (8 u64 |F|)
            assert np.max(np.abs(got[ok] - 0.625)) <= 8 * sat.U64 * 0.625 * 2, entry
