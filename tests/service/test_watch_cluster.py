"""``satbake watch --cluster``: the daemon's loop with its bakes as tasks on Dask distributed.

Guards against: a cluster daemon that publishes an input twice, differs from a local daemon by a
byte, quarantines a bad file differently (or not at all), loses the exactly-once record when the
scheduler goes away (or hangs, or prints a traceback), keeps OUT locked when the scheduler cannot
be reached, submits tasks out of input order or with resources no worker declares, and accepts
``--jobs`` beside ``--cluster``.

The daemon runs in this process (``satbake_cli.main``) on a module-wide ``LocalCluster`` of 2
worker processes x 1 thread, each declaring ``MEMORY=2e9``; the probes are the shared ones at
64 x 32 with seeded gains (``tests/helpers/dask_tasks.py``).  Figures: docs/distributed.md.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import sqlite3
import threading
import time
from collections import Counter
from pathlib import Path

import distributed
import pytest
from satbake_cli import main

from satbake.errors import ExitCode
from satbake.service import cluster
from satbake.service.batch import BASELINE_BYTES, estimate_memory
from satbake.service.watch import LOCK_NAME, STATE_NAME
from tests.helpers import faults
from tests.helpers.dask_tasks import (
    SEEN,
    SMALL_FLAGS,
    SMALL_SETTINGS,
    output_tree,
    record_tasks,
    scheduler_and_workers,
    small_probes,
)

FLAGS, SETTINGS = SMALL_FLAGS, SMALL_SETTINGS
DAEMON = ["--once", "--settle", "0.2", "--quarantine-after", "0", *FLAGS]
PROBES = 5
pytestmark = pytest.mark.usefixtures("daemon_deadline")  # tests/service/conftest.py


@pytest.fixture(scope="module")
def local():
    """The module's LocalCluster (2 processes x 1 thread, MEMORY=2e9 each), recording tasks."""
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=50,
            resources={"MEMORY": 2e9},
        ) as cluster_,
        distributed.Client(cluster_, set_as_default=False) as client,
    ):
        record_tasks(client)
        yield cluster_


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> list[Path]:
    return small_probes(tmp_path_factory.mktemp("sources"), PROBES + 1)


def _inbox(folder: Path, sources: list[Path], *, bad: bool = True) -> Path:
    """INBOX with the first PROBES sources (in a subfolder, one of them), a truncated EXR and
    a text file; returns INBOX."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, source in enumerate(sources[:PROBES]):
        target = folder / ("sub" if i == 3 else "") / source.name
        target.parent.mkdir(exist_ok=True)
        shutil.copyfile(source, target)
    if bad:
        (folder / "bad.exr").write_bytes(sources[0].read_bytes()[:300])  # truncated
        (folder / "notes.txt").write_text("not a probe\n")
    return folder


def _watch(capsys, inbox: Path, out: Path, *args: str) -> tuple[int, list[dict], list[str]]:
    """``satbake watch INBOX -o OUT ARGS`` here: (exit code, its JSON events, other lines)."""
    code = main(["watch", str(inbox), "-o", str(out), *args])
    err = capsys.readouterr().err.splitlines()
    events = [json.loads(line) for line in err if line.startswith("{")]
    return code, events, [line for line in err if not line.startswith("{")]


def _history(out: Path) -> list[tuple[str, str]]:
    db = sqlite3.connect(f"file:{out / STATE_NAME}?mode=ro", uri=True)
    try:
        return db.execute("SELECT name, outcome FROM history ORDER BY id").fetchall()
    finally:
        db.close()


def _failed(out: Path) -> dict[str, str]:
    """OUT/failed: each file's text (error reports without their time), or its size."""
    found = {}
    for path in sorted((out / "failed").iterdir()):
        if path.name.endswith(".error.txt"):
            lines = path.read_text().splitlines()
            found[path.name] = "\n".join(x for x in lines if not x.startswith("when:"))
        else:
            found[path.name] = str(path.stat().st_size)
    return found


def _partials(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.name.endswith((".partial", ".claim"))]


def test_watch_cluster_once_publishes_each_input_once_as_a_local_watch_does(
    local, sources, tmp_path, capsys
):
    # OUT-a (cluster) and OUT-b (local): names of one length, as the snapshot paths in OUT are
    # what a long error is cut to length with before INBOX's path replaces them.
    inbox = _inbox(tmp_path / "in", sources)
    toml = tmp_path / "satbake.toml"
    toml.write_text(f'[pipeline]\ncluster = "{local.scheduler_address}"\n')
    start = time.perf_counter()
    code, events, lines = _watch(capsys, inbox, tmp_path / "out-a", *DAEMON, "--config", str(toml))
    dask_seconds = time.perf_counter() - start
    assert code == ExitCode.PARTIAL, lines  # two inputs quarantined
    assert events[0]["event"] == "start" and events[0]["cluster"] == local.scheduler_address
    assert lines == []  # JSON events only: no traceback, no Dask chatter
    for name in ("bad.exr", "notes.txt"):  # moved out: put them back for the local daemon
        shutil.copyfile(tmp_path / "out-a" / "failed" / name, inbox / name)

    start = time.perf_counter()
    local_code, local_events, _ = _watch(
        capsys, inbox, tmp_path / "out-b", *DAEMON, "--jobs", "1", "--no-config"
    )
    local_seconds = time.perf_counter() - start
    assert local_code == code
    names = sorted([*(f"p{i:02d}.exr" for i in range(PROBES) if i != 3), "sub/p03.exr"])
    history = _history(tmp_path / "out-a")
    baked = Counter(n for n, outcome in history if outcome == "baked")
    assert sorted(baked) == names and set(baked.values()) == {1}  # each once
    assert sorted(n for n, o in history if o == "quarantined") == ["bad.exr", "notes.txt"]
    assert sorted(_history(tmp_path / "out-b")) == sorted(history)
    tree = output_tree(tmp_path / "out-a")
    assert tree == output_tree(tmp_path / "out-b") and len(tree) == PROBES * 4  # byte-identical
    assert _failed(tmp_path / "out-a") == _failed(tmp_path / "out-b")

    def quarantined(log: list[dict]) -> list[tuple]:
        return sorted(
            (e["name"], e["why"], e["error_kind"]) for e in log if e["event"] == "quarantined"
        )

    assert quarantined(events) == quarantined(local_events)
    assert not _partials(tmp_path / "out-a")
    with capsys.disabled():
        print(
            f"\nwatch --once, {PROBES} probes + 2 bad: cluster {dask_seconds:.2f} s, "
            f"local --jobs 1 {local_seconds:.2f} s"
        )

    # The tasks as the scheduler got them: input order (dispatch order: by name), MEMORY.
    starts = [e["name"] for e in events if e["event"] == "bake-start"]
    seen = {k: v for k, v in dict(SEEN).items() if k.startswith("satbake-watch-")}
    assert len(seen) == len(starts) == PROBES + 1  # the five and bad.exr (read on a worker)
    order = sorted(seen, key=lambda k: int(k.rsplit("-", 1)[1]))
    assert [seen[k][1][0] for k in order] == list(range(PROBES + 1))  # priority 0, -1, -2...
    estimates = {estimate_memory(inbox / n, SETTINGS) for n in names} | {BASELINE_BYTES}
    assert all(seen[k][0] is not None and seen[k][0]["MEMORY"] in estimates for k in order)

    again, events, _ = _watch(capsys, inbox, tmp_path / "out-a", *DAEMON, "--config", str(toml))
    assert again == ExitCode.OK and _history(tmp_path / "out-a") == history  # nothing twice
    assert not [e for e in events if e["event"] == "bake-start"]


def test_a_scheduler_that_goes_away_ends_the_daemon_and_a_restart_resumes(
    local, sources, tmp_path, capsys
):
    """``dask scheduler`` + ``dask worker`` processes (every bake 1 s half written); the
    scheduler SIGKILLed mid-bake; the daemon exits 4 with one line; a restart bakes the rest."""
    inbox = _inbox(tmp_path / "in", sources, bad=False)
    out = tmp_path / "out"
    killed: list[float] = []
    published: list[str] = []
    with scheduler_and_workers(tmp_path, faults.env(slow=1.0)) as (scheduler, address):

        def kill_mid_bake() -> None:  # once a bake is published and another is half written
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not (
                list(out.glob("*/manifest.json")) and list(out.glob(".*.partial/*.exr.slow"))
            ):
                time.sleep(0.02)
            published.extend(m.parent.name for m in out.glob("*/manifest.json"))
            scheduler.kill()
            killed.append(time.monotonic())

        killer = threading.Thread(target=kill_mid_bake)
        killer.start()
        code, events, lines = _watch(capsys, inbox, out, *DAEMON, "--cluster", address)
        stopped = time.monotonic()
        killer.join(timeout=60)
    assert code == ExitCode.NO_BACKEND == 4
    assert len(lines) == 1 and lines[0].startswith(
        "satbake: error: the Dask scheduler went away ("
    ), lines
    assert "satbake watch resumes from its state database" in lines[0]
    assert events[-1]["event"] == "stop" and events[-1]["code"] == 4
    assert killed and stopped - killed[0] < 10
    done = {n for n, o in _history(out) if o == "baked"}
    assert len(done) < PROBES
    db = sqlite3.connect(out / STATE_NAME)
    statuses = {s for (s,) in db.execute("SELECT status FROM jobs")}
    db.close()
    assert statuses <= {"queued"}  # none left 'baking': the next start takes them up
    for manifest in out.glob("*/manifest.json"):  # whatever was published is whole
        files = json.loads(manifest.read_text())["files"]
        assert all((manifest.parent / f["path"]).is_file() for f in files)

    code, events, lines = _watch(capsys, inbox, out, *DAEMON, "--cluster", local.scheduler_address)
    assert code == ExitCode.OK, lines
    baked = Counter(n for n, o in _history(out) if o == "baked")
    assert len(baked) == PROBES and set(baked.values()) == {1}  # each input recorded once
    assert not _partials(out)
    outcomes = {Path(e["dest"]).name: e["outcome"] for e in events if e["event"] == "baked"}
    assert published and all(outcomes.get(n, "unchanged") == "unchanged" for n in published)
    with capsys.disabled():
        print(
            f"\nscheduler killed: daemon exit 4 in {stopped - killed[0]:.2f} s; published "
            f"before {len(published)}, recorded before {len(done)} of {PROBES}; restart: "
            f"{Counter(outcomes.values())}"
        )


def test_an_unreachable_scheduler_is_exit_4_and_lets_go_of_out(
    tmp_path, sources, capsys, monkeypatch
):
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", 1.0)
    inbox = _inbox(tmp_path / "in", sources, bad=False)
    code, _, lines = _watch(
        capsys, inbox, tmp_path / "out", *DAEMON, "--cluster", "tcp://127.0.0.1:9"
    )
    assert code == ExitCode.NO_BACKEND
    assert len(lines) == 1 and lines[0].startswith(
        "satbake: error: tcp://127.0.0.1:9: cannot reach the Dask scheduler"
    )
    fd = os.open(tmp_path / "out" / LOCK_NAME, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released: a new daemon may start
    finally:
        os.close(fd)
    assert not [p for p in (tmp_path / "out").iterdir() if not p.name.startswith(".")]


def test_jobs_with_cluster_is_a_usage_error(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    code, _, lines = _watch(
        capsys, tmp_path / "in", tmp_path / "out", "--once", "--cluster", "local:2", "--jobs", "2"
    )
    assert code == ExitCode.USAGE == 2
    assert len(lines) == 1 and "--jobs" in lines[0] and "--cluster" in lines[0]
    assert not (tmp_path / "out").exists()
