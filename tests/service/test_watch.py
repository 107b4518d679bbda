"""The watched-folder daemon: reliability under crashes, floods, slow writers, bad files, ENOSPC.

Real processes (``python -m satbake_cli watch``), real files, small probes (32 x 16, faces of 16),
explicit deadlines everywhere (``_wait``), and each test prints its figures: files in, files
baked, failures quarantined, duplicates, partial outputs.  The settle logic itself is tested in
process with an injected clock (no sleeping).  Faults (ENOSPC, a slow bake) are injected through
the worker hook of :mod:`satbake.service.batch` (``tests/helpers/faults.py``); a real full disk (a
1 MiB tmpfs) is tested where this machine lets the tests mount one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio
import pytest

from satbake.errors import SettingsError
from satbake.manifest import read_manifest
from satbake.service.watch import STATE_NAME, WatchBusy, Watcher, WatchOptions, sanitise
from satbake.settings import Settings
from tests.helpers import faults
from tests.helpers.paths import ROOT

SETTLE = "0.3"
BASE_ARGS = [
    "--face-size",
    "16",
    "--backend",
    "cpu",
    "--orders",
    "1,2",
    "--outputs",
    "faces,sat",
    "--no-config",
]
pytestmark = pytest.mark.usefixtures("daemon_deadline")  # tests/service/conftest.py


# --- helpers -------------------------------------------------------------------------------------


def _wait(condition: Callable[[], Any], timeout: float, what: str, step: float = 0.05) -> Any:
    """Poll ``condition`` until it is truthy or ``timeout`` seconds pass (then fail)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(step)


def _exr(path: Path, value: float = 1.0, *, nan: bool = False, size=(32, 16)) -> Path:
    """A tiny float equirect probe (distinct content per ``value``)."""
    width, height = size
    image = np.full((height, width, 3), value, np.float32)
    image[0, 0] += 0.5  # not constant: the faces and tables have some structure
    if nan:
        image[3, 5] = np.nan
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".tmp-{path.name}.exr"  # OIIO picks its writer by the extension
    out = oiio.ImageOutput.create(str(tmp))
    assert out.open(str(tmp), oiio.ImageSpec(width, height, 3, oiio.FLOAT)), oiio.geterror()
    out.write_image(image)
    out.close()
    os.replace(tmp, path)
    return path


def _png(path: Path) -> Path:
    out = oiio.ImageOutput.create(str(path.with_suffix(".png")))
    out.open(str(path.with_suffix(".png")), oiio.ImageSpec(32, 16, 3, oiio.UINT8))
    out.write_image(np.full((16, 32, 3), 0.5, np.float32))
    out.close()
    path.with_suffix(".png").rename(path)
    return path


class Daemon:
    """``satbake watch`` in a subprocess (its own session) with its JSON-lines log in a file."""

    def __init__(self, inbox: Path, out: Path, *args: str, env: dict[str, str] | None = None):
        self.log_path = inbox.parent / f"watch-{time.monotonic_ns()}.log"  # never on OUT
        environment = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")]),
            **(env or {}),
        }
        environment.pop("SATBAKE_BACKEND", None)
        self._log = self.log_path.open("w")
        command = [sys.executable, "-m", "satbake_cli", "watch", str(inbox), "-o", str(out)]
        self.proc = subprocess.Popen(
            [*command, "--settle", SETTLE, *BASE_ARGS, *args],
            env=environment,
            stdout=subprocess.DEVNULL,
            stderr=self._log,
            start_new_session=True,
        )

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        records = []
        for line in self.log_path.read_text().splitlines():
            if not line.startswith("{"):  # multiprocessing's resource tracker after a kill -9
                continue
            record = json.loads(line)
            if kind is None or record["event"] == kind:
                records.append(record)
        return records

    def wait_events(self, kind: str, count: int, timeout: float) -> list[dict[str, Any]]:
        return _wait(
            lambda: len(self.events(kind)) >= count and self.events(kind),
            timeout,
            f"{count} {kind!r} events (log: {self.log_path})",
        )

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> tuple[int, float]:
        start = time.monotonic()
        self.proc.send_signal(sig)
        code = self.proc.wait(timeout=timeout)
        return code, time.monotonic() - start

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        _wait(lambda: not _group_alive(self.proc.pid), 10, "the daemon's workers to exit")
        self._log.close()


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def daemon(
    inbox: Path, out: Path, *args: str, env: dict[str, str] | None = None
) -> Iterator[Daemon]:
    d = Daemon(inbox, out, *args, env=env)
    try:
        yield d
    finally:
        d.close()


def _history(out: Path) -> list[tuple[str, str, str]]:
    db = sqlite3.connect(f"file:{out / STATE_NAME}?mode=ro", uri=True, timeout=10)
    try:
        return db.execute("SELECT name, sha256, outcome FROM history ORDER BY id").fetchall()
    finally:
        db.close()


def _outputs(out: Path) -> list[str]:
    """The visible output folders (relative names) holding a manifest."""
    return sorted(
        str(p.parent.relative_to(out))
        for p in out.rglob("manifest.json")
        if not any(part.startswith(".") for part in p.relative_to(out).parts)
    )


def _partial_outputs(out: Path, *, running: bool = False) -> list[str]:
    """Visible output folders that are not complete bakes, plus (``running`` False) leftover
    staging folders, which a running bake legitimately has."""
    bad = []
    for manifest in out.rglob("manifest.json"):
        if any(part.startswith(".") for part in manifest.relative_to(out).parts):
            continue
        folder = manifest.parent
        data = read_manifest(folder)
        for entry in data["files"]:
            path = folder / entry["path"]
            if not path.is_file():
                bad.append(str(path))
            elif path.suffix == ".exr":
                inp = oiio.ImageInput.open(str(path))
                if inp is None or inp.read_image() is None:
                    bad.append(f"{path}: {oiio.geterror()}")
                if inp is not None:
                    inp.close()
    for folder in out.rglob("*"):
        rel = folder.relative_to(out).parts
        if rel[0] in ("failed",) or rel[0].startswith(".satbake"):
            continue
        if not folder.is_dir():
            continue
        leftover = not running and folder.name.endswith((".partial", ".old"))
        incomplete = not folder.name.startswith(".") and not (folder / "manifest.json").exists()
        if leftover or (incomplete and any(p.is_file() for p in folder.iterdir())):
            bad.append(str(folder))
    return bad


def _figures(name: str, files_in: int, out: Path, **extra: Any) -> dict[str, Any]:
    history = _history(out)
    baked = [h for h in history if h[2] == "baked"]
    counts = Counter((n, s) for n, s, _ in baked)
    figures = {
        "files_in": files_in,
        "files_baked": len({n for n, _, _ in baked}),
        "quarantined": sum(1 for h in history if h[2] == "quarantined"),
        "duplicates": sum(c - 1 for c in counts.values()),
        "partial_outputs": len(_partial_outputs(out)),
        **extra,
    }
    print(f"\n[{name}] " + ", ".join(f"{k}={v}" for k, v in figures.items()))
    return figures


def _drop(source: Path, inbox: Path, name: str | None = None) -> Path:
    """Move a finished file into INBOX atomically (how well-behaved producers deliver)."""
    target = inbox / (name or source.name)
    os.replace(source, target)
    return target


# --- in-process: settle logic with an injected clock ---------------------------------------------


class FakeClock:
    """The daemon's monotonic clock; :meth:`wall` is its wall clock, advancing with it (files
    written now have an mtime of about ``wall()``, and age as ``now`` is moved on)."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.epoch = time.time() - self.now

    def __call__(self) -> float:
        return self.now

    def wall(self) -> float:
        return self.epoch + self.now

    def touch(self, path: Path, seconds_ago: float = 0.0) -> None:
        """Set ``path``'s mtime to the fake wall clock, ``seconds_ago`` before it."""
        stamp = int((self.wall() - seconds_ago) * 1e9)
        os.utime(path, ns=(stamp, stamp))


def _watcher(inbox: Path, out: Path, clock: FakeClock, **options: Any) -> Watcher:
    events: list[dict[str, Any]] = []

    def log(event: str, level: str = "info", **fields: Any) -> None:
        events.append({"event": event, **fields})

    opts = WatchOptions(
        **{
            "settle": 2.0,
            "poll": True,
            "poll_interval": 0.0,
            "inline": True,
            "once": True,
            **options,
        }
    )
    settings = Settings(face_size=16, backend="cpu", outputs=("faces", "sat"))
    watcher = Watcher(inbox, out, settings, opts, log=log, clock=clock, wall_clock=clock.wall)
    watcher.events = events  # type: ignore[attr-defined]
    return watcher


def _baked(watcher: Watcher) -> list[str]:
    return [e["name"] for e in watcher.events if e["event"] == "baked"]  # type: ignore[attr-defined]


def test_settle_exactly_once_and_new_content_with_a_fake_clock(tmp_path):
    """No sleeping: the clock decides when a file is complete; state makes restarts idempotent."""
    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    inbox.mkdir()
    probe = _exr(inbox / "sky.exr", 1.0)
    watcher = _watcher(inbox, out, clock)
    watcher.step()
    clock.now += 1.9
    watcher.step()
    assert _baked(watcher) == [], "taken before it settled"
    with probe.open("ab") as handle:  # still being written: the settle time starts again
        handle.write(b"")
    os.utime(probe, ns=(time.time_ns(), time.time_ns() + 10**6))
    watcher.step()
    clock.now += 1.9
    watcher.step()
    assert _baked(watcher) == []
    clock.now += 0.2
    watcher.step()
    assert _baked(watcher) == ["sky.exr"]
    os.utime(probe, ns=(time.time_ns(), time.time_ns() + 5 * 10**6))  # touched, same bytes
    clock.now += 10
    watcher.step()
    clock.now += 10
    watcher.step()
    assert _baked(watcher) == ["sky.exr"], "same content baked twice"
    watcher.close()
    restarted = _watcher(inbox, out, clock)
    for _ in range(3):
        clock.now += 5
        restarted.step()
    assert _baked(restarted) == [], "a restart baked a processed file again"
    _exr(inbox / "sky.exr", 2.0)  # replaced with new content: baked again
    for _ in range(3):
        clock.now += 5
        restarted.step()
    assert _baked(restarted) == ["sky.exr"]
    restarted.close()
    assert read_manifest(out / "sky")["input"]["path"] == str((inbox / "sky.exr").resolve())
    _figures("fake clock", 1, out, versions=2)


def test_names_are_sanitised_and_nothing_is_written_outside_out(tmp_path):
    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    names = [
        "-rf.exr",
        "a b;c$(d).exr",
        "ünï cødé.exr",
        "failed.exr",
        "sky.exr",
        "sub/sky.exr",
        ".hidden.exr",
        "upload.exr.part",
    ]
    for i, name in enumerate(names):
        _exr(inbox / name, 1.0 + i)
    (inbox / "sky.tif").write_bytes((inbox / "sky.exr").read_bytes())  # same stem, other type

    def elsewhere() -> dict[Path, int]:
        return {
            p: p.stat().st_mtime_ns
            for p in tmp_path.rglob("*")
            if p.relative_to(tmp_path).parts[0] not in ("in", "out")
        }

    before = elsewhere()
    watcher = _watcher(inbox, out, clock)
    for _ in range(3):
        clock.now += 5
        watcher.step()
    watcher.close()
    # satbake.service.naming's policy, one folder directly inside OUT each; taken in name order.
    expected = ["rf", "a_b_c__d_", "ünï_cødé", "failed-2", "sky", "sky-2", "sub_sky"]
    assert _outputs(out) == sorted(expected)
    assert all(p.resolve().is_relative_to(out.resolve()) for p in out.rglob("*"))
    assert elsewhere() == before, "something was written outside OUT"
    assert sanitise("../../etc/passwd") == "_._etc_passwd" and sanitise("...") == "probe"
    _figures("names", len(names) + 1, out, ignored=2)


def _events(watcher: Watcher, kind: str) -> list[dict[str, Any]]:
    return [e for e in watcher.events if e["event"] == kind]  # type: ignore[attr-defined]


def _garbage(path: Path, seed: int = 7) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(bytes(np.random.default_rng(seed).integers(0, 256, 4000, dtype=np.uint8)))
    return path


def test_a_writer_that_pauses_past_settle_is_held_not_quarantined_then_baked(tmp_path):
    """Half an EXR, then a pause longer than settle: held (not quarantined), baked once whole."""
    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    inbox.mkdir()
    whole = _exr(tmp_path / "whole.exr", 1.0, size=(64, 32)).read_bytes()
    probe = inbox / "slow.exr"
    probe.write_bytes(whole[: len(whole) // 2])  # the writer pauses half-way
    clock.touch(probe)
    watcher = _watcher(inbox, out, clock)  # settle 2 s
    assert watcher.options.hold_window == 10.0  # max(5 x settle, 10 s)
    watcher.step()
    clock.now += 2.5
    watcher.step()  # settled, tried, fails to read
    assert len(_events(watcher, "bake-start")) == 1
    (held,) = _events(watcher, "held")
    assert held["name"] == "slow.exr" and held["quarantine_after"] == 10.0
    assert held["retry_in_s"] == pytest.approx(7.5, abs=0.01)
    for _ in range(2):  # the writer is still paused: 7.5 s in all, well past settle
        clock.now += 2.5
        watcher.step()
        assert not _events(watcher, "quarantined") and probe.exists()
    assert not (out / "failed").exists()
    with probe.open("ab") as handle:  # the writer comes back and finishes the file
        handle.write(whole[len(whole) // 2 :])
    clock.touch(probe)
    watcher.step()  # it changed: it settles again, as any new file does
    assert _baked(watcher) == []
    clock.now += 2.5
    watcher.step()
    watcher.close()
    assert _baked(watcher) == ["slow.exr"] and not _events(watcher, "quarantined")
    import hashlib

    manifest = read_manifest(out / "slow")
    assert manifest["input"]["sha256"] == hashlib.sha256(whole).hexdigest()
    assert not (out / "failed").exists() and probe.exists()
    assert [o for _, _, o in _history(out)] == ["baked"]
    _figures("paused writer", 1, out, held=1)


@pytest.mark.parametrize(
    ("options", "window"),
    [({}, 10.0), ({"quarantine_after": 6.0}, 6.0), ({"settle": 3.0}, 15.0)],
    ids=["default", "quarantine_after=6", "settle=3"],
)
def test_garbage_that_never_changes_is_quarantined_only_after_the_window(tmp_path, options, window):
    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    inbox.mkdir()
    junk = _garbage(inbox / "junk.exr")
    clock.touch(junk)
    start = clock.now
    watcher = _watcher(inbox, out, clock, **options)
    assert watcher.options.hold_window == window
    watcher.step()
    clock.now += watcher.options.settle + 0.5
    watcher.step()
    assert len(_events(watcher, "held")) == 1 and not _events(watcher, "quarantined")
    while clock.now + 0.5 < start + window:  # unchanged, but not yet for the whole window
        clock.now += 0.5
        watcher.step()
        assert not _events(watcher, "quarantined"), clock.now - start
        assert junk.exists() and not (out / "failed").exists()
    clock.now = start + window + 0.01
    watcher.step()
    watcher.close()
    (quarantined,) = _events(watcher, "quarantined")
    assert quarantined["name"] == "junk.exr" and not junk.exists()
    assert (out / "failed" / "junk.exr").exists()
    assert "junk.exr" in (out / "failed" / "junk.exr.error.txt").read_text()
    assert len(_events(watcher, "bake-start")) == 2, "read once settled, once after the window"
    _figures(f"garbage, window {window:g} s", 1, out, held=1)


def test_an_old_bad_file_is_quarantined_at_once_and_a_future_mtime_waits_one_window(tmp_path):
    """Only a recently modified file is held; an mtime ahead of our clock (a share's clock)
    holds it for one window as the daemon itself counts, never longer."""
    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    inbox.mkdir()
    old = _garbage(inbox / "old.exr", 1)
    clock.touch(old, seconds_ago=3600)
    ahead = _garbage(inbox / "ahead.exr", 2)
    clock.touch(ahead, seconds_ago=-3600)
    watcher = _watcher(inbox, out, clock)
    watcher.step()
    clock.now += 2.5
    watcher.step()
    assert [e["name"] for e in _events(watcher, "quarantined")] == ["old.exr"]
    assert [e["name"] for e in _events(watcher, "held")] == ["ahead.exr"]
    failed_at = clock.now
    while clock.now + 0.5 < failed_at + 10.0:
        clock.now += 0.5
        watcher.step()
    assert [e["name"] for e in _events(watcher, "quarantined")] == ["old.exr"]
    clock.now = failed_at + 10.01
    watcher.step()
    watcher.close()
    assert [e["name"] for e in _events(watcher, "quarantined")] == ["old.exr", "ahead.exr"]
    assert sorted(p.name for p in (out / "failed").iterdir() if p.suffix == ".exr") == [
        "ahead.exr",
        "old.exr",
    ]


def test_output_folders_follow_the_naming_policy_and_stay_the_same_after_a_restart(tmp_path):
    """satbake.service.naming for the daemon: one distinct folder directly inside OUT per input,
    whatever the sanitiser drops, never the daemon's own folders (case-folded); persisted across
    restarts."""
    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    names = [
        "sky.exr",
        "-sky.exr",  # the cleaner drops leading dashes and trailing dots: all "sky"
        "--sky.exr",
        "sky..exr",
        "sky .exr",
        "a b.exr",  # characters replaced by "_": all "a_b"
        "a;b.exr",
        "a_b.exr",
        "-.exr",  # nothing left: "probe"
        "probe.exr",
        "failed.exr",  # the daemon's reserved folders, in any case
        "FAILED.exr",
        "sub/failed.exr",
        "satbake-work.exr",
        "Satbake-Work.exr",
    ]
    for i, name in enumerate(names):
        _exr(inbox / name, 1.0 + i)
    for hidden in ("..exr", "...exr", ".exr"):  # hidden files are never inputs
        (inbox / hidden).write_bytes((inbox / "sky.exr").read_bytes())
    watcher = _watcher(inbox, out, clock)
    for _ in range(3):
        clock.now += 5
        watcher.step()
    dests = {e["name"]: Path(e["dest"]) for e in _events(watcher, "baked")}
    assert sorted(dests) == sorted(names)
    from satbake.service.naming import key

    def check(folders: list[Path]) -> None:
        assert len({key(f.name) for f in folders}) == len(folders), folders
        for folder in folders:
            assert folder.parent == out.resolve() and folder != out.resolve(), folder
            assert not folder.name.startswith(".") and folder.name not in (".", "..")
            assert key(folder.name) not in {"failed", "satbake-work", ".satbake-work"}, folder

    check(list(dests.values()))
    assert {n: d.name for n, d in dests.items()} == {
        "sky.exr": "sky",  # a name that is its own stem keeps it
        "--sky.exr": "sky-2",
        "-sky.exr": "sky-3",
        "sky..exr": "sky-4",
        "sky .exr": "sky_",
        "a_b.exr": "a_b",
        "a b.exr": "a_b-2",
        "a;b.exr": "a_b-3",
        "probe.exr": "probe",
        "-.exr": "probe-2",
        "FAILED.exr": "FAILED-2",
        "failed.exr": "failed-3",
        "sub/failed.exr": "sub_failed",
        "Satbake-Work.exr": "Satbake-Work-2",
        "satbake-work.exr": "satbake-work-3",
    }
    assert _outputs(out) == sorted(d.name for d in dests.values())
    assert not any((out / h).exists() for h in ("probe-5", "exr")), "a hidden file was baked"
    # Names no scan hands over still get safe folders (defence in depth).
    odd = [watcher._dest(n) for n in ("..exr", "...exr", ".exr", "..", "x/../..exr")]
    check([*dests.values(), *odd])
    watcher.close()

    # An older daemon's nested folder stays its input's and reserves its first component.
    db = sqlite3.connect(out / STATE_NAME)
    with db:
        db.execute("INSERT INTO dests VALUES ('deep/sky', 'deep/old.exr')")
    db.close()
    for i, name in enumerate(names):  # new content for every input, and newcomers
        _exr(inbox / name, 50.0 + i)
    for name in ("Sky.exr", "deep.exr", "new/sky.exr"):
        _exr(inbox / name, 90.0)
    restarted = _watcher(inbox, out, clock)
    for _ in range(3):
        clock.now += 5
        restarted.step()
    restarted.close()
    again = {e["name"]: Path(e["dest"]) for e in _events(restarted, "baked")}
    assert {n: again[n] for n in names} == dests, "a restart renamed an output folder"
    assert again["deep.exr"].name == "deep-2" and again["new/sky.exr"].name == "new_sky"
    assert key(again["Sky.exr"].name) not in {key(d.name) for d in dests.values()}
    check([*again.values(), *odd])
    _figures("naming policy", len(names) + 3, out, versions=2)


def test_the_daemon_records_what_a_scene_or_flag_skipped(tmp_path):
    from satbake.pipeline.scene import explicit_needs

    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    _exr(inbox / "sky.exr", 1.0)
    settings = Settings(face_size=16, backend="cpu", outputs=("faces", "sh"))
    options = WatchOptions(settle=1.0, poll=True, poll_interval=0.0, inline=True, once=True)
    watcher = Watcher(
        inbox,
        out,
        settings,
        options,
        needs=explicit_needs(no_diffuse=True),
        log=lambda *a, **k: None,
        clock=clock,
    )
    for _ in range(2):
        clock.now += 2
        watcher.step()
    watcher.close()
    manifest = read_manifest(out / "sky")
    assert manifest["settings"]["outputs"] == ["faces"]
    assert {"what": "sh", "why": "--no-diffuse was given", "by": "--no-diffuse"} in manifest[
        "skipped"
    ]


def test_one_daemon_per_out_and_folders_must_not_nest(tmp_path):
    inbox, out, clock = tmp_path / "in", tmp_path / "out", FakeClock()
    inbox.mkdir()
    first = _watcher(inbox, out, clock)
    with pytest.raises(WatchBusy) as info:
        _watcher(inbox, out, clock)
    assert info.value.exit_code == 7
    first.close()
    _watcher(inbox, out, clock).close()  # the lock is released with the first daemon
    with pytest.raises(SettingsError):
        _watcher(inbox, inbox / "out", clock)


# --- real processes ------------------------------------------------------------------------------


def test_kill9_mid_bake_then_restart_rebakes_with_no_partial_output(tmp_path):
    inbox, out = tmp_path / "in", tmp_path / "out"
    inbox.mkdir()
    for i in range(3):
        _exr(inbox / f"p{i}.exr", 1.0 + i)
    with daemon(inbox, out, "--poll", "--poll-interval", "0.1", env=faults.env(slow=30)) as d:
        marker = _wait(lambda: list(out.glob(".*.partial/*.slow")), 30, "a half-written bake")
        half = marker[0].parent
        os.kill(d.proc.pid, signal.SIGKILL)  # the daemon only: its workers must die with it
        d.proc.wait(timeout=5)
        _wait(lambda: not _group_alive(d.proc.pid), 10, "the workers to die with the daemon")
        visible = [p.name for p in out.iterdir() if not p.name.startswith(".")]
        assert visible == [], f"partial output visible after kill -9: {visible}"
        assert half.exists(), "the staging folder is hidden, and only the restart removes it"
    with daemon(inbox, out, "--once", "--poll", "--poll-interval", "0.1") as d:
        assert d.proc.wait(timeout=60) == 0, d.log_path.read_text()
        assert d.events("recovered"), "the interrupted bake was not reported"
    figures = _figures("kill -9", 3, out, restarts=1)
    assert figures["files_baked"] == 3 and figures["duplicates"] == 0
    assert figures["partial_outputs"] == 0 and not half.exists()
    assert Counter(n for n, _, o in _history(out) if o == "baked") == {
        f"p{i}.exr": 1 for i in range(3)
    }


def test_200_files_dropped_at_once_are_each_baked_exactly_once(tmp_path):
    inbox, out, staging = tmp_path / "in", tmp_path / "out", tmp_path / "staging"
    inbox.mkdir()
    files = [_exr(staging / f"f{i:03d}.exr", 1.0 + i / 64) for i in range(200)]
    with daemon(inbox, out, "--jobs", "2") as d:  # inotify (watchdog)
        d.wait_events("start", 1, 30)
        time.sleep(0.5)  # the observer is up (its start is logged before the first scan)
        start = time.monotonic()
        for f in files:
            _drop(f, inbox)
        d.wait_events("baked", 200, 120)
        elapsed = time.monotonic() - start
        code, stop_s = d.stop()
        assert code == 0
        assert len(d.events("baked")) == 200
    figures = _figures(
        "200 at once",
        200,
        out,
        seconds=round(elapsed, 1),
        per_second=round(200 / elapsed, 1),
        stop_s=round(stop_s, 2),
    )
    assert figures["files_baked"] == 200 and figures["duplicates"] == 0
    assert figures["quarantined"] == 0 and figures["partial_outputs"] == 0
    assert len(_outputs(out)) == 200


def test_a_file_written_slowly_in_chunks_is_baked_once_after_it_is_complete(tmp_path):
    inbox, out = tmp_path / "in", tmp_path / "out"
    inbox.mkdir()
    data = {
        name: _exr(tmp_path / name, v, size=(256, 128)).read_bytes()
        for name, v in (("one-open.exr", 1.0), ("appends.exr", 2.0))
    }
    done: dict[str, float] = {}

    def write(name: str, reopen: bool) -> None:
        chunks = [
            data[name][i : i + len(data[name]) // 6 + 1]
            for i in range(0, len(data[name]), len(data[name]) // 6 + 1)
        ]
        path = inbox / name
        handle = path.open("wb")
        for chunk in chunks:
            handle.write(chunk)
            handle.flush()
            if reopen:  # close-after-write between chunks: must not fool the daemon
                handle.close()
            time.sleep(0.15)  # < settle: the file keeps changing
            if reopen:
                handle = path.open("ab")
        handle.close()
        done[name] = time.time()

    with daemon(inbox, out) as d:
        d.wait_events("start", 1, 30)
        time.sleep(0.5)
        writers = [threading.Thread(target=write, args=(n, n == "appends.exr")) for n in data]
        for w in writers:
            w.start()
        for w in writers:
            w.join(timeout=20)
        baked = d.wait_events("baked", 2, 30)
        time.sleep(float(SETTLE) * 2)  # nothing more arrives afterwards
        starts = d.events("bake-start")
        assert d.stop()[0] == 0
    assert sorted(e["name"] for e in starts) == sorted(data), starts
    for event in starts:
        from datetime import datetime

        started = datetime.fromisoformat(event["ts"]).timestamp()
        assert started >= done[event["name"]], f"{event['name']} taken before it was complete"
    import hashlib

    for event in baked:
        manifest = read_manifest(event["dest"])
        assert manifest["input"]["sha256"] == hashlib.sha256(data[event["name"]]).hexdigest()
    figures = _figures("slow writer", 2, out, chunks=7, gap_s=0.15)
    assert figures["files_baked"] == 2 and figures["duplicates"] == 0


def test_bad_inputs_are_quarantined_with_the_reason_and_the_daemon_goes_on(tmp_path):
    inbox, out = tmp_path / "in", tmp_path / "out"
    inbox.mkdir()
    good = _exr(tmp_path / "good.exr", 1.0).read_bytes()
    cases = {
        "truncated.exr": (good[: len(good) // 2], "truncated"),
        "corrupt.exr": (
            bytes(np.random.default_rng(7).integers(0, 256, 4000, dtype=np.uint8)),
            "not a readable image",
        ),
        "nan.exr": (_exr(tmp_path / "nan.exr", 1.0, nan=True).read_bytes(), "NaN"),
        "empty.exr": (b"", "empty file"),
        "notes.txt": (b"not a probe\n", "unsupported file type .txt"),
        "photo.exr": (_png(tmp_path / "photo.exr").read_bytes(), "LDR"),
    }
    with daemon(inbox, out, "--poll", "--poll-interval", "0.1", "--jobs", "2") as d:
        for name, (content, _) in cases.items():
            (tmp_path / f"drop-{name}").write_bytes(content)
            _drop(tmp_path / f"drop-{name}", inbox, name)
        # Fresh files that fail to read are held for a writer that may have paused (10 s at this
        # settle), then quarantined; a wrong file type is quarantined at once.
        quarantined = d.wait_events("quarantined", len(cases), 45)
        assert d.proc.poll() is None, "the daemon died on bad input"
        held = {e["name"] for e in d.events("held")}
        assert "truncated.exr" in held and "empty.exr" in held and "notes.txt" not in held
        _drop(_exr(tmp_path / "after.exr", 3.0), inbox)
        d.wait_events("baked", 1, 30)
        assert d.stop()[0] == 0
    assert sorted(e["name"] for e in quarantined) == sorted(cases)
    for name, (_, reason) in cases.items():
        note = (out / "failed" / f"{name}.error.txt").read_text()
        assert reason in note and name in note, note
        assert (out / "failed" / name).exists() and not (inbox / name).exists()
    figures = _figures("bad inputs", len(cases) + 1, out)
    assert figures["quarantined"] == len(cases) and figures["files_baked"] == 1
    assert figures["partial_outputs"] == 0


def _assert_never_corrupt(out: Path, stop: threading.Event, seen: list[str]) -> None:
    while not stop.is_set():
        with contextlib.suppress(OSError, ValueError):  # a folder renamed away while we looked
            seen.extend(_partial_outputs(out, running=True))
        time.sleep(0.02)


def test_disk_full_injected_enospc_no_corrupt_output_and_retried_later(tmp_path):
    """The ENOSPC fault: the first 3 EXR writes fail as ENOSPC after writing garbage."""
    inbox, out = tmp_path / "in", tmp_path / "out"
    inbox.mkdir()
    counter = tmp_path / "enospc"
    counter.write_text("3")
    watcher_stop, corrupt = threading.Event(), []
    checker = threading.Thread(target=_assert_never_corrupt, args=(out, watcher_stop, corrupt))
    with daemon(
        inbox,
        out,
        "--poll",
        "--poll-interval",
        "0.1",
        "--retry-delay",
        "0.2",
        env=faults.env(enospc=counter),
    ) as d:
        checker.start()
        for i in range(2):
            _drop(_exr(tmp_path / f"full{i}.exr", 1.0 + i), inbox)
        d.wait_events("baked", 2, 60)
        retries = d.events("retry")
        assert d.stop()[0] == 0
    watcher_stop.set()
    checker.join(timeout=10)
    assert counter.read_text() == "0" and len(retries) == 3, retries
    assert all("No space left on device" in r["error"] for r in retries)
    assert corrupt == [], f"corrupt output visible: {corrupt}"
    figures = _figures("ENOSPC (injected)", 2, out, enospc_failures=3, retries=len(retries))
    assert figures["files_baked"] == 2 and figures["partial_outputs"] == 0


def _tmpfs(path: Path, size: str) -> bool:
    path.mkdir()
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        timeout=10,
    )
    return result.returncode == 0


def test_disk_full_real_tmpfs_no_corrupt_output_and_retried_later(tmp_path):
    """OUT on a 4 MiB tmpfs, full but for 300 KiB: a real ENOSPC in the bake, then success."""
    inbox, out_fs = tmp_path / "in", tmp_path / "fs"
    if not _tmpfs(out_fs, "4m"):
        pytest.skip("cannot mount a tmpfs here (needs root): the injected ENOSPC test covers it")
    try:
        inbox.mkdir()
        out = out_fs / "out"
        noise = np.random.default_rng(3).random((32, 64, 3)).astype(np.float32) + 0.1
        probe = tmp_path / "noisy.exr"
        spec = oiio.ImageSpec(64, 32, 3, oiio.FLOAT)
        writer = oiio.ImageOutput.create(str(probe))
        writer.open(str(probe), spec)
        writer.write_image(noise)
        writer.close()
        args = [
            "--poll",
            "--poll-interval",
            "0.1",
            "--retry-delay",
            "0.3",
            "--no-cache",
            "--face-size",
            "64",
        ]
        with daemon(inbox, out, *args) as d:
            d.wait_events("start", 1, 30)
            time.sleep(0.5)  # the state database exists: now fill the disk
            ballast = out_fs / "ballast"
            fd = os.open(ballast, os.O_WRONLY | os.O_CREAT)
            with pytest.raises(OSError):
                while True:
                    os.write(fd, b"\0" * 65536)
            os.close(fd)
            os.truncate(ballast, ballast.stat().st_size - 300 * 1024)  # room for all but the bake
            _drop(probe, inbox)
            failures = d.wait_events("retry", 1, 30)
            assert "No space left on device" in failures[0]["error"], failures[0]
            assert not (out / "noisy").exists() and _partial_outputs(out, running=True) == []
            ballast.unlink()
            d.wait_events("baked", 1, 60)
            assert d.stop()[0] == 0
        figures = _figures("ENOSPC (tmpfs)", 1, out, real_enospc_failures=len(failures))
        assert figures["files_baked"] == 1 and figures["partial_outputs"] == 0
    finally:
        subprocess.run(["umount", "-l", str(out_fs)], capture_output=True, timeout=10)


def test_symlink_out_of_inbox_is_refused(tmp_path):
    inbox, out, outside = tmp_path / "in", tmp_path / "out", tmp_path / "outside"
    inbox.mkdir()
    secret = _exr(outside / "secret.exr", 5.0)
    _exr(outside / "folder" / "deep.exr", 6.0)
    before = secret.read_bytes()
    _exr(inbox / "real.exr", 1.0)
    (inbox / "evil.exr").symlink_to(secret)
    (inbox / "inside.exr").symlink_to(inbox / "real.exr")
    (inbox / "linked-folder").symlink_to(outside / "folder", target_is_directory=True)
    with daemon(inbox, out, "--once", "--poll") as d:
        assert d.proc.wait(timeout=60) == 6, d.log_path.read_text()  # 6: inputs quarantined
        refused = d.events("quarantined")
    assert sorted(e["name"] for e in refused) == ["evil.exr", "linked-folder"]
    assert {e["error_kind"] for e in refused} == {"Refused"}
    assert (out / "failed" / "evil.exr").is_symlink()  # the link moved, its target untouched
    assert "outside INBOX" in (out / "failed" / "evil.exr.error.txt").read_text()
    assert secret.read_bytes() == before and not (out / "evil").exists()
    assert _outputs(out) == ["inside", "real"]
    assert (outside / "folder" / "deep.exr").exists() and not (out / "deep").exists()
    figures = _figures("symlinks", 4, out, refused=2)
    assert figures["files_baked"] == 2 and figures["quarantined"] == 2


def test_sigterm_abandons_a_running_bake_cleanly_within_10_s(tmp_path):
    inbox, out = tmp_path / "in", tmp_path / "out"
    inbox.mkdir()
    _exr(inbox / "slow.exr", 1.0)
    with daemon(inbox, out, "--poll", "--grace", "1", env=faults.env(slow=60)) as d:
        _wait(lambda: list(out.glob(".*.partial/*.slow")), 30, "the bake to be half written")
        code, seconds = d.stop(signal.SIGTERM, timeout=10)
        assert code == 0 and seconds < 10
        assert d.events("abandoned") and d.events("stop")
    assert not list(out.glob(".*.partial")) and not (out / "slow").exists()
    with daemon(inbox, out, "--once", "--poll") as d:  # the abandoned job is still to do
        assert d.proc.wait(timeout=60) == 0
    figures = _figures("SIGTERM", 1, out, stop_seconds=round(seconds, 2))
    assert figures["files_baked"] == 1 and figures["partial_outputs"] == 0


def test_sigint_lets_the_running_bake_finish(tmp_path):
    inbox, out = tmp_path / "in", tmp_path / "out"
    inbox.mkdir()
    _exr(inbox / "finish.exr", 1.0)
    with daemon(inbox, out, "--poll", "--grace", "8", env=faults.env(slow=1)) as d:
        _wait(lambda: list(out.glob(".*.partial/*.slow")), 30, "the bake to be half written")
        code, seconds = d.stop(signal.SIGINT, timeout=10)
        assert code == 0 and d.events("baked") and not d.events("abandoned")
    figures = _figures("SIGINT", 1, out, stop_seconds=round(seconds, 2))
    assert figures["files_baked"] == 1 and figures["partial_outputs"] == 0
