"""Issue #14 [hardening] items 6 and 7: signals leave no staging; FIFOs never hang.

Real ``satbake bake`` processes; every file is made here.  A bake holds flock on its staging
folder; every bake start sweeps the staging folders no live process holds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.helpers import faults
from tests.helpers.hardening import file_tree, start_satbake

_FAST67 = ["--face-size", "16", "--backend", "cpu"]


def _probe67(folder: Path, name: str, scale: float = 1.0) -> Path:
    import numpy as np

    from tests.helpers.probes import equirect_image, smooth, write_image

    folder.mkdir(parents=True, exist_ok=True)
    image = (equirect_image(smooth, 32) * scale).astype(np.float32)
    return write_image(folder / name, image)


def _run67(*args: str, timeout: float = 60) -> tuple[int, str, str]:
    proc = start_satbake(*args)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError(f"satbake {' '.join(args)}: still running after {timeout} s") from None
    return proc.returncode, out, err


def _staging67(out: Path) -> list[Path]:
    return sorted(p for p in out.iterdir() if p.name.endswith((".partial", ".claim")))


def _wait_half_written67(out: Path, proc: subprocess.Popen[str], count: int = 1) -> None:
    """Until ``count`` staging folders hold their first EXR (the slow fault sleeps there)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if len(list(out.glob(".*.partial/*.exr.slow"))) >= count:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"no half-written staging folder in {out} within 60 s")


@pytest.fixture
def earlier67(tmp_path: Path) -> tuple[Path, Path, dict[str, bytes]]:
    """OUT holding an earlier result (``first``), and that result's bytes."""
    out = tmp_path / "out"
    first = _probe67(tmp_path / "in", "first.exr")
    code, _, err = _run67("bake", str(first), "-o", str(out), *_FAST67)
    assert code == 0, err
    return tmp_path, out, file_tree(out / "first")


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_sigterm_mid_bake_exits_130_and_leaves_no_staging(earlier67, jobs):
    tmp_path, out, before = earlier67
    probes = [_probe67(tmp_path / "in", f"late{n}.exr", 2.0 + n) for n in range(int(jobs))]
    proc = start_satbake(
        "bake", *map(str, probes), "-o", str(out), "-j", jobs, *_FAST67,
        env=faults.env(slow=60),
    )  # fmt: skip
    _wait_half_written67(out, proc, count=int(jobs))
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "satbake: interrupted" in err
    assert _staging67(out) == []
    assert not any((out / p.stem).exists() for p in probes)  # nothing half-made published
    assert file_tree(out / "first") == before


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_sigkill_mid_bake_staging_is_swept_by_the_next_bake(earlier67, jobs):
    tmp_path, out, before = earlier67
    probes = [_probe67(tmp_path / "in", f"late{n}.exr", 2.0 + n) for n in range(int(jobs))]
    args = ["bake", *map(str, probes), "-o", str(out), "-j", jobs, *_FAST67]
    proc = start_satbake(*args, env=faults.env(slow=60))
    _wait_half_written67(out, proc, count=int(jobs))
    proc.kill()  # the workers die with it (PR_SET_PDEATHSIG)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert len(_staging67(out)) == int(jobs)  # what SIGKILL leaves: nothing runs on SIGKILL
    assert not any((out / p.stem).exists() for p in probes)
    code, _, err = _run67(*args)
    assert code == 0, err
    assert _staging67(out) == []
    assert all((out / p.stem / "manifest.json").is_file() for p in probes)
    assert file_tree(out / "first") == before


def test_a_live_concurrent_bakes_staging_is_not_swept(earlier67):
    tmp_path, out, before = earlier67
    late = _probe67(tmp_path / "in", "late.exr", 3.0)
    stale = out / ".gone.x1y2z3.partial"  # a killed bake's leftover: nobody holds its lock
    stale.mkdir()
    (stale / "faces.exr").write_bytes(b"v/1\x01half")
    live = start_satbake("bake", str(late), "-o", str(out), *_FAST67, env=faults.env(slow=60))
    try:
        _wait_half_written67(out, live)
        (held,) = [p for p in _staging67(out) if p != stale]
        other = _probe67(tmp_path / "in", "other.exr", 0.5)
        code, _, err = _run67("bake", str(other), "-o", str(out), *_FAST67)
        assert code == 0, err
        assert not stale.exists()  # swept
        assert held.is_dir() and any(held.glob("*.exr.slow"))  # the live bake's, untouched
        assert live.poll() is None
    finally:
        live.send_signal(signal.SIGTERM)
        _, err = live.communicate(timeout=60)
    assert live.returncode == 130, err
    assert _staging67(out) == []
    assert (out / "other" / "manifest.json").is_file()
    assert file_tree(out / "first") == before


@pytest.mark.parametrize(
    "extra", [[], ["--no-cache"], ["-j", "2"]], ids=["cache", "no-cache", "j2"]
)
def test_a_fifo_beside_a_good_probe_fails_by_name_and_the_good_one_bakes(tmp_path, extra):
    good = _probe67(tmp_path / "in", "good.exr")
    fifo = tmp_path / "in" / "probe.exr"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    code, _, err = _run67("bake", str(good), str(fifo), "-o", str(out), *_FAST67, *extra)
    assert code == 6, err
    lines = [line for line in err.splitlines() if line.startswith("satbake: error:")]
    assert lines == [f"satbake: error: {fifo}: not a regular file (a FIFO)"]
    assert (out / "good" / "manifest.json").is_file()
    assert not (out / "probe").exists() and _staging67(out) == []


@pytest.mark.parametrize("form", ["glob", "folder"])
def test_a_fifo_matched_by_a_glob_or_in_a_folder_fails_by_name(tmp_path, form):
    _probe67(tmp_path / "in", "good.exr")
    fifo = tmp_path / "in" / "probe.exr"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    source = str(tmp_path / "in" / "*.exr") if form == "glob" else str(tmp_path / "in")
    code, _, err = _run67("bake", source, "-o", str(out), *_FAST67)
    assert code == 6, err
    lines = [line for line in err.splitlines() if line.startswith("satbake: error:")]
    assert lines == [f"satbake: error: {fifo}: not a regular file (a FIFO)"]
    assert (out / "good" / "manifest.json").is_file()


def test_a_fifo_alone_fails_with_exit_3_within_the_timeout(tmp_path):
    fifo = tmp_path / "probe.exr"
    os.mkfifo(fifo)
    code, _, err = _run67("bake", str(fifo), "-o", str(tmp_path / "out"), *_FAST67)
    assert code == 3, err
    assert err.strip() == f"satbake: error: {fifo}: not a regular file (a FIFO)"
    code, _, err = _run67("info", str(fifo))
    assert code == 3, err
    assert err.strip() == f"satbake: error: {fifo}: not a regular file (a FIFO)"


def test_watch_once_ignores_a_fifo_by_name_and_bakes_the_rest(tmp_path):
    import json

    inbox = tmp_path / "inbox"
    _probe67(inbox, "good.exr")
    os.mkfifo(inbox / "fifo.exr")
    out = tmp_path / "out"
    code, _, err = _run67(
        "watch", str(inbox), "-o", str(out), "--once", "--poll", "--settle", "0.2", *_FAST67
    )
    assert code == 0, err
    events = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    ignored = [e for e in events if e["event"] == "ignored"]
    assert [(e["name"], e["why"]) for e in ignored] == [("fifo.exr", "not a regular file")]
    assert (out / "good" / "manifest.json").is_file()
