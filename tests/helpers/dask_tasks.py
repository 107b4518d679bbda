"""For the ``--cluster`` tests: what the Dask scheduler saw of each task, and output trees.

:func:`record_tasks` installs a scheduler plugin that keeps, for every task submitted from then
on, its ``resource_restrictions`` and ``priority`` as the scheduler holds them
(``distributed.scheduler.TaskState``), read in ``update_graph``, when the task has just entered
the scheduler: a task that has finished and been released is no longer in ``scheduler.tasks``.
It works for a scheduler in this process (a ``distributed.LocalCluster``), whose plugin writes
into this module's :data:`SEEN`.

:func:`small_probes` makes the tests' probes: the shared probes downsampled to 64 x 32, each
scaled by its own seeded random gain (so no two have the same content).  :func:`output_tree` is
every output file of OUT, the manifests without what depends on the run,
so a cluster's bake and a local one compare equal when their files are the same bytes.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import distributed
import numpy as np
import OpenImageIO as oiio
from distributed import Client
from distributed.diagnostics.plugin import SchedulerPlugin

from satbake.settings import Settings
from tests.helpers.paths import shared_probes
from tests.helpers.probes import write_image

SEEN: dict[str, tuple[dict[str, float] | None, tuple[float, ...]]] = {}


class TaskRecorder(SchedulerPlugin):
    """Records each new task's (resource restrictions, priority) into :data:`SEEN`."""

    name = "satbake-test-task-recorder"

    def update_graph(self, scheduler: Any, *, tasks: list[Any], **kwargs: Any) -> None:
        for key in tasks:
            ts = scheduler.tasks.get(key)
            if ts is not None:
                restrictions = dict(ts.resource_restrictions or {}) or None
                SEEN[str(key)] = (restrictions, tuple(ts.priority or ()))


def _install(dask_scheduler: Any) -> None:
    dask_scheduler.add_plugin(TaskRecorder(), idempotent=True)


def record_tasks(client: Client) -> dict[str, tuple[dict[str, float] | None, tuple[float, ...]]]:
    """Start recording (idempotent); returns :data:`SEEN`, which fills as tasks arrive."""
    client.run_on_scheduler(_install)
    return SEEN


def output_tree(out: Path) -> dict[str, object]:
    """Every output file's bytes, and each manifest without what depends on the run: timings,
    the cache's bookkeeping (outcome, tables built or reused; its key is kept), the CPU device's
    thread count.  Hidden entries of OUT (cache, state, staging) and ``failed/`` are left out."""
    found: dict[str, object] = {}
    for path in sorted(out.rglob("*")):
        rel = path.relative_to(out).as_posix()
        if rel.startswith((".", "failed/")) or not path.is_file():
            continue
        if path.name == "manifest.json":
            manifest = json.loads(path.read_text())
            manifest.pop("timings")
            manifest["cache"] = {"key": manifest["cache"]["key"]}
            manifest["backend"].pop("device")
            manifest["backend"].pop("cached", None)  # tables from the SAT cache
            found[rel] = manifest
        else:
            found[rel] = path.read_bytes()
    return found


def small_probes(folder: Path, count: int, seed: int = 20261219) -> list[Path]:
    """``count`` probes ``p00.exr``... of 64 x 32 in ``folder`` (see the module)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sources = []
    for path in shared_probes():
        small = oiio.ImageBufAlgo.resize(oiio.ImageBuf(str(path)), roi=oiio.ROI(0, 64, 0, 32, 0, 1))
        sources.append(small.get_pixels(oiio.FLOAT)[:, :, :3])
    made = []
    for i in range(count):
        gain = rng.uniform(0.25, 4.0, size=3).astype(np.float32)
        made.append(write_image(folder / f"p{i:02d}.exr", sources[i % len(sources)] * gain))
    return made


@contextlib.contextmanager
def scheduler_and_workers(folder: Path, worker_env: dict[str, str]) -> Iterator[tuple[Any, str]]:
    """A real ``dask scheduler`` and ``dask worker --nworkers 2`` (the worked example of
    docs/distributed.md), the workers with ``worker_env``; yields (the scheduler process, its
    address) once both workers are connected, and kills everything on leaving."""
    dask = Path(sys.executable).parent / "dask"
    info = folder / "scheduler.json"
    quiet: dict[str, Any] = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--port", "0", "--no-dashboard", "--scheduler-file", info], **quiet
    )
    workers = subprocess.Popen(
        [dask, "worker", "--scheduler-file", info, "--nworkers", "2", "--nthreads", "1"],
        env={**os.environ, **worker_env},
        start_new_session=True,
        **quiet,
    )
    try:
        deadline = time.monotonic() + 30
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        address = json.loads(info.read_text())["address"]
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=30)
        yield scheduler, address
    finally:
        scheduler.kill()
        os.killpg(workers.pid, signal.SIGKILL)  # no orphan bake left behind
        scheduler.wait()
        workers.wait()


#: The small bake the cluster tests run (16-texel faces, two orders): command-line flags and the
#: same as Settings.
SMALL_FLAGS = ["--face-size", "16", "--backend", "cpu", "--orders", "1,2", "--outputs", "faces,sat"]
SMALL_SETTINGS = Settings(face_size=16, backend="cpu", orders=(1, 2), outputs=("faces", "sat"))


def worker_processes(**env: str) -> distributed.LocalCluster:
    """A LocalCluster of 2 worker processes x 1 thread, with ``env`` in the workers'
    environment (set while they start, restored afterwards)."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        return distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=50,
        )
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
