"""Many probes: globs, parallel workers within a memory budget, failures reported, exit codes.

Guards against: one bad or crashing probe stopping (or silently dropping) the rest of an asset
pipeline's bake, parallel bakes exceeding the memory the machine has, and parallel results that
differ from serial ones.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from satbake_cli import main

from satbake.errors import ExitCode
from satbake.service import batch
from satbake.service.batch import (
    Job,
    WorkerPool,
    bake_many,
    estimate_memory,
    image_size,
)
from satbake.settings import Settings
from tests.helpers import faults
from tests.helpers.paths import EXAMPLE_PROBE, ROOT

SETTINGS = Settings(face_size=16, backend="cpu", orders=(1, 2), outputs=("faces", "sat"))


def _probe(path: Path, value: float, size=(32, 16)) -> Path:
    width, height = size
    ramp = np.linspace(0.5, 1.5, width * height * 3, dtype=np.float32).reshape(height, width, 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(width, height, 3, oiio.FLOAT)), oiio.geterror()
    out.write_image(ramp * value)
    out.close()
    return path


def test_expand_inputs_globs_folders_and_unmatched(tmp_path):
    for name in ("a/one.exr", "a/two.hdr", "a/notes.txt", "b/c/three.exr"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    found, unmatched = batch.expand_inputs(
        [
            str(tmp_path / "a"),
            str(tmp_path / "**" / "*.exr"),
            str(tmp_path / "none*.exr"),
            str(tmp_path / "missing.exr"),
        ]
    )
    names = [Path(p).relative_to(tmp_path).as_posix() for p in found]
    assert names == ["a/one.exr", "a/two.hdr", "b/c/three.exr", "missing.exr"]
    assert unmatched == [str(tmp_path / "none*.exr")]


def test_destinations_keep_stems_and_separate_collisions(tmp_path):
    probes = ["x/sky.exr", "y/sky.exr", "sun.hdr", "z/sky.exr", "z/sky.exr"]
    names = [p.name for p in batch.destinations(probes, tmp_path)]
    assert names == ["x_sky", "y_sky", "sun", "z_sky", "z_sky-2"]


def test_image_size_from_headers_without_native_libraries(tmp_path):
    for suffix in (".exr", ".hdr", ".pfm", ".png"):
        path = tmp_path / f"p{suffix}"
        out = oiio.ImageOutput.create(str(path))
        fmt = oiio.UINT8 if suffix == ".png" else oiio.FLOAT
        out.open(str(path), oiio.ImageSpec(40, 20, 3, fmt))
        out.write_image(np.ones((20, 40, 3), np.float32))
        out.close()
        assert image_size(path) == (40, 20), suffix
    (tmp_path / "junk.exr").write_bytes(b"v/1\x01" + b"\xff" * 64)
    assert image_size(tmp_path / "junk.exr") is None
    assert image_size(tmp_path / "missing.exr") is None


def test_memory_estimate_grows_with_the_work(tmp_path):
    probe = _probe(tmp_path / "p.exr", 1.0, size=(256, 128))
    small = estimate_memory(probe, SETTINGS)
    assert small > batch.BASELINE_BYTES
    assert estimate_memory(probe, SETTINGS.replace(face_size=256)) > small
    assert estimate_memory(probe, SETTINGS.replace(orders=(1, 2, 3))) > small
    assert estimate_memory(tmp_path / "missing.exr", SETTINGS) == batch.BASELINE_BYTES


def test_pool_starts_jobs_only_within_the_budget():
    """White-box: the admission rule (one job always runs; then count and bytes both bound)."""
    pool = WorkerPool(jobs=3, budget=100)
    job = Job("p.exr", "o", SETTINGS)
    assert pool.has_room(500)  # nothing running: even an over-budget job starts (alone)
    pool._running[object()] = batch._Running(job, 60, solo=False)  # type: ignore[index]
    assert not pool.has_room(50) and pool.has_room(40)
    pool._running[object()] = batch._Running(job, 30, solo=False)  # type: ignore[index]
    assert pool.has_room(10) and not pool.has_room(11)
    pool._running[object()] = batch._Running(job, 1, solo=False)  # type: ignore[index]
    assert not pool.has_room(0)  # three jobs: the worker count is full
    pool._running.clear()
    pool._running[object()] = batch._Running(job, 500, solo=True)  # type: ignore[index]
    assert not pool.has_room(1)  # an over-budget job runs alone


def test_parallel_bake_matches_serial_and_reports_failures_in_order(tmp_path):
    probes = [_probe(tmp_path / "in" / f"p{i}.exr", 1.0 + i) for i in range(4)]
    bad = tmp_path / "in" / "bad.exr"
    bad.write_bytes(b"not an exr")
    inputs = [probes[0], bad, *probes[1:]]
    start = time.perf_counter()
    parallel = bake_many(inputs, tmp_path / "par", SETTINGS, jobs=2)
    t_parallel = time.perf_counter() - start
    serial = bake_many(inputs, tmp_path / "ser", SETTINGS, jobs=1)
    assert [r.ok for r in serial] == [r.ok for r in parallel]
    assert [r.ok for r in parallel] == [True, False, True, True, True]
    assert [Path(r.probe).name for r in parallel] == [Path(p).name for p in inputs]
    assert parallel[1].exit_code == ExitCode.BAD_INPUT and "bad.exr" in parallel[1].error
    for p in probes:
        a = (tmp_path / "par" / p.stem / "sat_order2.exr").read_bytes()
        assert a == (tmp_path / "ser" / p.stem / "sat_order2.exr").read_bytes()
    assert batch.overall_exit_code([r.exit_code for r in parallel]) == ExitCode.PARTIAL
    print(f"\n5 probes (1 bad) on 2 workers: {t_parallel:.2f} s; outputs equal to a serial bake")


def test_a_worker_crash_fails_only_its_probe(tmp_path, monkeypatch):
    """The crash fault kills the worker baking 'crash*': the others are retried, then baked."""
    probes = [_probe(tmp_path / f"p{i}.exr", 1.0 + i) for i in range(3)]
    crash = _probe(tmp_path / "crash.exr", 9.0)
    for name, value in faults.env(crash="crash").items():
        monkeypatch.setenv(name, value)
    results = bake_many(
        [probes[0], crash, probes[1], probes[2]], tmp_path / "out", SETTINGS, jobs=2
    )
    assert [r.ok for r in results] == [True, False, True, True], [r.error for r in results]
    assert results[1].error_kind == "WorkerDied" and results[1].exit_code == ExitCode.INTERNAL
    print(f"\nworker crash: 1 probe failed ({results[1].error}), 3 baked")


def test_a_worker_hook_that_names_nothing_is_a_usage_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(batch.WORKER_HOOK_VARIABLE, "tests.helpers.faults:no_such_function")
    code = main(["bake", str(_probe(tmp_path / "p.exr", 1.0)), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.splitlines()
    assert code == ExitCode.USAGE and len(err) == 1 and "SATBAKE_WORKER_HOOK" in err[0], err


def test_overall_exit_codes():
    assert batch.overall_exit_code([0, 0]) == ExitCode.OK
    assert batch.overall_exit_code([3, 3]) == ExitCode.BAD_INPUT
    assert batch.overall_exit_code([1]) == ExitCode.INTERNAL
    assert batch.overall_exit_code([0, 3]) == ExitCode.PARTIAL
    assert batch.overall_exit_code([3, 5]) == ExitCode.PARTIAL


def test_cli_globs_jobs_and_json_summary(tmp_path, capsys):
    for i in range(3):
        _probe(tmp_path / "in" / f"sky{i}.exr", 1.0 + i)
    (tmp_path / "in" / "empty.exr").write_bytes(b"")
    args = [
        "bake",
        str(tmp_path / "in" / "*.exr"),
        "-o",
        str(tmp_path / "out"),
        "--face-size",
        "16",
        "--backend",
        "cpu",
        "--outputs",
        "faces,sat",
        "--json",
        "--jobs",
        "2",
    ]
    assert main(args) == ExitCode.PARTIAL
    summary = json.loads(capsys.readouterr().out)
    assert summary["summary"]["ok"] == 3 and summary["summary"]["failed"] == 1
    assert summary["summary"]["jobs"] == 2 and summary["exit_code"] == ExitCode.PARTIAL
    failed = [r for r in summary["results"] if not r["ok"]]
    assert failed[0]["error_kind"] == "ProbeError" and "empty" in failed[0]["error"]
    assert main(args) == ExitCode.PARTIAL  # again: the three good ones are unchanged
    again = json.loads(capsys.readouterr().out)
    assert again["summary"]["unchanged"] == 3
    code = main(["bake", str(tmp_path / "nothing*.exr"), "-o", str(tmp_path / "o2")])
    assert code == ExitCode.BAD_INPUT
    assert "no probe file matches" in capsys.readouterr().err


def test_cli_exit_codes_in_a_real_process(tmp_path):
    """The documented codes, from a real `satbake` process: 0, 3, 6 and 2."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")])}
    env.pop("SATBAKE_BACKEND", None)
    (tmp_path / "bad.exr").write_bytes(b"junk")
    base = [
        sys.executable,
        "-m",
        "satbake_cli",
        "bake",
        "-o",
        str(tmp_path / "o"),
        "-q",
        "--face-size",
        "16",
        "--backend",
        "cpu",
        "--outputs",
        "faces,sat",
        "--jobs",
        "1",
    ]
    cases = {
        ExitCode.OK: [str(EXAMPLE_PROBE)],
        ExitCode.BAD_INPUT: [str(tmp_path / "bad.exr")],
        ExitCode.PARTIAL: [str(EXAMPLE_PROBE), str(tmp_path / "bad.exr")],
        ExitCode.USAGE: [str(EXAMPLE_PROBE), "--orders", "7"],
    }
    for expected, extra in cases.items():
        result = subprocess.run(
            [*base, *extra], env=env, capture_output=True, text=True, timeout=120
        )
        assert result.returncode == expected, (extra, result.stderr)
    # The command leaves with os._exit when no worker process ran: its output is still complete.
    result = subprocess.run(
        [*base, str(EXAMPLE_PROBE), "--json", "--force"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == ExitCode.OK, result.stderr
    assert json.loads(result.stdout)["results"][0]["ok"] is True


@pytest.mark.parametrize("jobs", [1, 2])
def test_json_summary_is_the_only_stdout(tmp_path, capsys, jobs):
    code = main(
        [
            "bake",
            str(EXAMPLE_PROBE),
            "-o",
            str(tmp_path),
            "--face-size",
            "16",
            "--backend",
            "cpu",
            "--outputs",
            "faces",
            "--json",
            "--jobs",
            str(jobs),
        ]
    )
    assert code == ExitCode.OK
    json.loads(capsys.readouterr().out)  # nothing else on stdout


def test_the_batch_parent_spawns_its_workers_before_any_heavy_import(tmp_path):
    """The parent of a batch parses, plans and spawns without numpy, the compiled kernels or the
    image libraries (each worker imports them itself; in the parent they only delayed the
    workers by ~0.25 s): a real `satbake bake --jobs 2` records what it had imported at its
    first submit."""
    probes = [_probe(tmp_path / f"p{i}.exr", 1.0 + i) for i in range(2)]
    record = tmp_path / "imported.json"
    script = f"""
import concurrent.futures, json, sys
original = concurrent.futures.ProcessPoolExecutor.submit
def submit(self, *args, **kwargs):
    heavy = ("numpy", "satbake.native", "OpenImageIO", "PyOpenColorIO", "OpenEXR")
    seen = sorted(h for h in heavy if any(m == h or m.startswith(h + ".") for m in sys.modules))
    with open({str(record)!r}, "w") as out:
        json.dump(seen, out)
    concurrent.futures.ProcessPoolExecutor.submit = original
    return original(self, *args, **kwargs)
concurrent.futures.ProcessPoolExecutor.submit = submit
from satbake_cli import main
sys.exit(main(sys.argv[1:]))
"""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")])}
    flags = ["-o", str(tmp_path / "o"), "-q", "--face-size", "16", "--backend", "cpu"]
    flags += ["--outputs", "faces", "--jobs", "2"]
    result = subprocess.run(
        [sys.executable, "-c", script, "bake", *map(str, probes), *flags],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == ExitCode.OK, result.stderr
    assert json.loads(record.read_text()) == []


def test_workers_get_their_environment_and_the_caller_keeps_its_own(monkeypatch):
    """While workers spawn: one BLAS thread per worker's share of the CPUs and numpy's huge-page
    requests off, each only where the caller has not set it; the caller's environment after."""
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.delenv(batch.HUGEPAGE_VARIABLE, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "7")  # the user's own value wins
    before = dict(os.environ)
    with batch.worker_environment(3):
        assert os.environ["OPENBLAS_NUM_THREADS"] == "3" and os.environ["OMP_NUM_THREADS"] == "7"
        assert os.environ[batch.HUGEPAGE_VARIABLE] == "0"
    assert dict(os.environ) == before


def test_the_command_turns_numpy_huge_pages_off_unless_told(monkeypatch):
    """`satbake` (satbake_cli.entry) sets NUMPY_MADVISE_HUGEPAGE=0 before numpy loads, unless the
    user set it; the exit code is main's."""
    import satbake_cli

    seen = []

    def fake_main():
        seen.append(os.environ.get("NUMPY_MADVISE_HUGEPAGE"))
        return 3

    def fake_exit(code):
        raise SystemExit(code)

    monkeypatch.setattr(satbake_cli, "main", fake_main)
    monkeypatch.setattr(satbake_cli.os, "_exit", fake_exit)
    for user, expected in ((None, "0"), ("1", "1")):
        if user is None:
            monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
        else:
            monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", user)
        with pytest.raises(SystemExit) as exit_info:
            satbake_cli.entry()
        assert exit_info.value.code == 3 and seen[-1] == expected
