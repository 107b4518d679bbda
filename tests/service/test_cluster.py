"""``satbake bake --cluster``: the batch on a real Dask ``distributed.LocalCluster``.

Guards against: a cluster bake that differs from a local one by a byte, a worker killed mid-bake
leaving a half-written result in OUT or stalling the batch, a bad probe failing differently from
locally (or taking the good ones with it), two batches racing on one OUT publishing twice or
leaving staging behind, and an unreachable scheduler hanging or printing a traceback.

Every cluster here is a ``LocalCluster`` of 2 worker processes of 1 thread each (CI has 2 cores
and no GPU); the probes are the shared probes, downsampled to 64 x 32 and scaled by seeded
random gains.  The figures these tests measure are in docs/distributed.md.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import distributed
import pytest
from satbake_cli import main

from satbake.errors import ExitCode
from satbake.service import cluster
from satbake.service.batch import Job
from satbake.settings import Settings
from tests.helpers import faults
from tests.helpers.dask_tasks import (
    SMALL_FLAGS,
    SMALL_SETTINGS,
    output_tree,
    scheduler_and_workers,
    small_probes,
    worker_processes,
)

FLAGS, SETTINGS = SMALL_FLAGS, SMALL_SETTINGS
PROBES = 50  # the batch of 50


@pytest.fixture(scope="module")
def scheduler():
    """A LocalCluster shared by the tests that need no fault hooks: its scheduler address."""
    with worker_processes() as local:
        yield local.scheduler_address


@pytest.fixture(scope="module")
def probes(tmp_path_factory) -> list[Path]:
    """PROBES small equirect probes from the shared ones, each with its own seeded gain."""
    return small_probes(tmp_path_factory.mktemp("probes"), PROBES)


_tree = output_tree  # the slow fault's ``*.slow`` markers are never published: none is here


def _partials(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.name.endswith((".partial", ".claim"))]


def _bake(capsys, *args: str) -> tuple[int, dict, str]:
    """``satbake bake ARGS --json``: (exit code, JSON summary, stderr)."""
    code = main(["bake", *args, "--json"])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def test_a_cluster_batch_is_byte_identical_to_a_local_one(scheduler, probes, tmp_path, capsys):
    names = [str(p) for p in probes]
    start = time.perf_counter()
    local_code, _, _ = _bake(capsys, *names, "-o", str(tmp_path / "local"), "--jobs", "1", *FLAGS)
    local_seconds = time.perf_counter() - start
    start = time.perf_counter()
    code, summary, _ = _bake(
        capsys, *names, "-o", str(tmp_path / "dask"), "--cluster", scheduler, *FLAGS
    )
    cluster_seconds = time.perf_counter() - start
    assert local_code == code == ExitCode.OK
    assert summary["summary"]["tasks"] == PROBES and summary["summary"]["workers"] == 2
    assert summary["summary"]["baked"] == PROBES  # every gain differs: no probe reuses another
    assert [r["probe"] for r in summary["results"]] == names  # input order
    assert _tree(tmp_path / "dask") == _tree(tmp_path / "local")
    assert len(_tree(tmp_path / "dask")) == PROBES * 4
    assert not _partials(tmp_path / "dask")
    seconds = f"local --jobs 1 {local_seconds:.2f} s, cluster {cluster_seconds:.2f} s"
    print(f"\n{PROBES} probes: {seconds}", file=sys.stderr)

    again_code, again, _ = _bake(
        capsys, *names, "-o", str(tmp_path / "dask"), "--cluster", scheduler, *FLAGS
    )
    assert again_code == ExitCode.OK and again["summary"]["unchanged"] == PROBES


def test_a_bad_probe_fails_its_task_with_the_local_error(scheduler, probes, tmp_path, capsys):
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"v/1\x01 not an OpenEXR file")
    names = [str(probes[0]), str(bad), str(probes[1])]
    code, summary, dask_err = _bake(
        capsys, *names, "-o", str(tmp_path / "dask"), "--cluster", scheduler, *FLAGS
    )
    local_code, local, local_err = _bake(
        capsys, *names, "-o", str(tmp_path / "local"), "--jobs", "1", *FLAGS
    )
    assert code == local_code == ExitCode.PARTIAL
    failed = [r for r in summary["results"] if not r["ok"]]
    assert [(r["probe"], r["exit_code"], r["error_kind"]) for r in failed] == [
        (str(bad), ExitCode.BAD_INPUT, "ProbeError")
    ]
    assert failed[0]["error"] == next(r for r in local["results"] if not r["ok"])["error"]
    assert "\n" not in failed[0]["error"]
    line = f"satbake: error: {failed[0]['error']}\n"
    assert line in dask_err and line in local_err
    assert sorted(p.name for p in (tmp_path / "dask").iterdir() if p.name[0] != ".") == [
        "p00",
        "p01",
    ]


def test_a_worker_killed_mid_bake_is_rescheduled_and_nothing_partial_is_published(probes, tmp_path):
    out = tmp_path / "out"
    names = [str(p) for p in probes[:4]]
    killed: list[int] = []
    seen_partial: list[str] = []
    # Every bake sleeps 1.5 s after its first EXR file, its staging folder half written.
    with worker_processes(**faults.env(slow=1.5)) as local, distributed.Client(local) as client:
        results: list = []
        errors: list[BaseException] = []

        def batch() -> None:
            try:
                results.extend(
                    cluster.bake_cluster(
                        names, out, SETTINGS, client=client, cache_dir=out / ".satbake-cache"
                    )
                )
            except BaseException as exc:  # reported below
                errors.append(exc)

        runner = threading.Thread(target=batch)
        runner.start()
        deadline = time.monotonic() + 30
        while not killed and time.monotonic() < deadline:
            for marker in out.glob(".*.partial/*.exr.slow"):
                name = marker.parent.name[1:].split(".")[0]  # .p00.<random>.partial
                processing = client.processing()
                keys = {str(k) for tasks in processing.values() for k in tasks}
                key = next(k for k in keys if k.endswith(f"-{int(name[1:])}"))
                worker = next(w for w, tasks in processing.items() if key in map(str, tasks))
                pid = client.run(os.getpid, workers=[worker])[worker]
                seen_partial.append(name)
                assert not (out / name).exists()  # half written: only in staging
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.05)
        runner.join(timeout=60)
        assert not runner.is_alive() and not errors, errors
    assert killed, "no bake was caught in the middle"
    assert [r.ok for r in results] == [True] * 4, [r.error for r in results]
    assert not _partials(out)
    # The killed probe was baked again elsewhere and is complete: its every file is the one a
    # local bake makes.
    main(["bake", *names, "-o", str(tmp_path / "local"), "--jobs", "1", "-q", *FLAGS])
    assert _tree(out) == _tree(tmp_path / "local")
    assert seen_partial and (out / seen_partial[0] / "manifest.json").is_file()


def test_a_scheduler_that_goes_away_ends_the_batch_and_a_rerun_resumes(probes, tmp_path):
    """The worked example of docs/distributed.md (``dask scheduler``, ``dask worker``), its
    scheduler SIGKILLed mid-bake."""
    out = tmp_path / "out"
    names = [str(p) for p in probes[:8]]
    errors: list[BaseException] = []
    with scheduler_and_workers(tmp_path, faults.env(slow=1.0)) as (scheduler, address):

        def batch() -> None:  # every bake: 1 s half written
            try:
                cluster.bake_cluster(
                    names, out, SETTINGS, address=address, cache_dir=out / ".satbake-cache"
                )
            except BaseException as exc:  # what the CLI prints: checked below
                errors.append(exc)

        runner = threading.Thread(target=batch)
        runner.start()
        deadline = time.monotonic() + 30
        while not list(out.glob(".*.partial/*.exr.slow")) and time.monotonic() < deadline:
            time.sleep(0.05)
        scheduler.kill()  # mid-bake
        runner.join(timeout=30)
        assert not runner.is_alive()
    assert len(errors) == 1 and isinstance(errors[0], cluster.ClusterUnavailable), errors
    assert errors[0].exit_code == ExitCode.NO_BACKEND
    assert str(errors[0]).startswith("the Dask scheduler went away (") and "\n" not in str(
        errors[0]
    )
    published = sorted(p.name for p in out.iterdir() if p.name[0] != ".")
    assert len(published) < len(names)
    for name in published:  # whatever was published is whole
        manifest = json.loads((out / name / "manifest.json").read_text())
        assert all((out / name / f["path"]).is_file() for f in manifest["files"])
    with worker_processes() as local, distributed.Client(local) as client:
        results = cluster.bake_cluster(
            names, out, SETTINGS, client=client, cache_dir=out / ".satbake-cache"
        )
    assert all(r.ok for r in results)
    assert {r.outcome for r in results if Path(r.out).name in published} <= {"unchanged"}
    assert not _partials(out)  # the killed bakes' staging, swept


def test_two_batches_racing_on_one_out_publish_one_result_each(scheduler, probes, tmp_path):
    out = tmp_path / "out"
    names = [str(p) for p in probes[:12]]
    outcomes: list[list[str]] = [[], []]

    def batch(slot: int) -> None:
        with distributed.Client(scheduler, set_as_default=False) as client:
            results = cluster.bake_cluster(
                names, out, SETTINGS, client=client, cache_dir=out / ".satbake-cache"
            )
            outcomes[slot] = [r.outcome if r.ok else r.error for r in results]

    runners = [threading.Thread(target=batch, args=(slot,)) for slot in (0, 1)]
    for runner in runners:
        runner.start()
    for runner in runners:
        runner.join(timeout=60)
    assert all(o for o in outcomes), outcomes
    # Each probe was baked by exactly one batch; the other found its result (locks: cache.py).
    for first, second in zip(*outcomes, strict=True):
        assert sorted([first, second]) in (["baked", "reused"], ["baked", "unchanged"])
    assert not _partials(out)
    assert sorted(p.name for p in out.iterdir() if p.name[0] != ".") == [
        Path(n).stem for n in names
    ]
    for name in names:
        manifest = json.loads((out / Path(name).stem / "manifest.json").read_text())
        assert all((out / Path(name).stem / f["path"]).is_file() for f in manifest["files"])


def test_an_unreachable_scheduler_is_one_line_and_exit_4(probes, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", 1.0)
    start = time.perf_counter()
    code = main(
        ["bake", str(probes[0]), "-o", str(tmp_path / "o"), "--cluster", "tcp://127.0.0.1:9"]
    )
    err = capsys.readouterr().err
    assert code == ExitCode.NO_BACKEND == 4
    assert err.startswith("satbake: error: tcp://127.0.0.1:9: cannot reach the Dask scheduler")
    assert err.count("\n") == 1
    assert time.perf_counter() - start < 15
    assert not (tmp_path / "o" / "p00").exists()


def test_a_bad_cluster_address_is_a_settings_error(tmp_path, capsys):
    code = main(["bake", "x.exr", "-o", str(tmp_path / "o"), "--cluster", "local:0"])
    assert code == ExitCode.USAGE
    assert capsys.readouterr().err.count("\n") == 1
    with pytest.raises(Exception, match="expected tcp://HOST:PORT"):
        cluster.parse_address("host:8786")
    assert cluster.parse_address("local:3") == ("local", 3)
    assert cluster.parse_address("tcp://h:8786") == ("tcp://h:8786", 0)


def test_cluster_in_satbake_toml(tmp_path, probes, capsys):
    (tmp_path / "satbake.toml").write_text('[pipeline]\ncluster = "local:2"\n')
    code, summary, _ = _bake(
        capsys,
        str(probes[0]),
        str(probes[1]),
        "-o",
        str(tmp_path / "o"),
        "--config",
        str(tmp_path / "satbake.toml"),
        *FLAGS,
    )
    assert code == ExitCode.OK
    assert summary["summary"]["cluster"] == "local:2" and summary["summary"]["workers"] == 2


def test_without_dask_the_cluster_is_exit_4_with_the_install_hint(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the extra were not installed
    code = main(["bake", "x.exr", "-o", str(tmp_path / "o"), "--cluster", "local:2"])
    err = capsys.readouterr().err
    assert code == ExitCode.NO_BACKEND
    assert err == (
        "satbake: error: --cluster needs Dask distributed, which is not installed (distributed): "
        "pip install 'satbake[cluster]' (or bash scripts/setup.sh --cluster)\n"
    )


def test_cluster_from_the_environment_and_a_bad_one_named():
    from satbake.config import load_config
    from satbake.errors import SettingsError

    config = load_config(env={"SATBAKE_CLUSTER": "tcp://farm:8786"}, discover=False)
    assert config.options.cluster == "tcp://farm:8786"
    with pytest.raises(SettingsError, match="'farm:8786': expected tcp://HOST:PORT"):
        load_config(env={"SATBAKE_CLUSTER": "farm:8786"}, discover=False)


def _annotations(dask_scheduler, prefix: str) -> dict[str, tuple[dict | None, tuple]]:
    """On the scheduler: each held task of ``prefix``'s (resource restrictions, priority)."""
    return {
        str(key): (ts.resource_restrictions, ts.priority)
        for key, ts in dask_scheduler.tasks.items()
        if str(key).startswith(prefix)
    }


def _submit_three(client, backend: str) -> tuple[cluster.ClusterPool, dict]:
    """Three jobs of missing probes (each fails at once as bad input) with estimates 0.5, 3 and
    0.1 GB; returns the pool and the tasks' annotations as the scheduler holds them."""
    pool = cluster.ClusterPool(client, Settings(backend=backend), prefix="satbake-annotations")
    for i, estimate in enumerate((500_000_000, 3_000_000_000, 100_000_000)):
        job = Job(f"/nonexistent/a{i}.exr", f"/nonexistent/out/a{i}", Settings(backend=backend))
        pool.submit(job, estimate)
    deadline = time.monotonic() + 10  # submissions travel on the batched stream, rpc apart
    seen: dict = {}
    while len(seen) < 3 and time.monotonic() < deadline:
        seen = client.run_on_scheduler(_annotations, prefix=pool._prefix)  # futures held: kept
        time.sleep(0.01)
    return pool, {int(key.rsplit("-", 1)[1]): value for key, value in seen.items()}


def test_tasks_carry_priority_memory_and_gpu_where_the_workers_declare_them(scheduler):
    """Priority by input order; MEMORY (capped at the workers' 1 GB) and GPU only on a cluster
    whose workers declare them; on one that declares none, no resource, and the tasks run."""
    declared = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=50,
        resources={"MEMORY": 1e9, "GPU": 1},
    )
    with declared, distributed.Client(declared, set_as_default=False) as client:
        for backend, gpu in (("gl", {"GPU": 1}), ("cl", {"GPU": 1}), ("auto", {})):
            pool, seen = _submit_three(client, backend)
            assert sorted(seen) == [0, 1, 2]
            assert [seen[i][0] for i in range(3)] == [
                {**gpu, "MEMORY": 500_000_000},
                {**gpu, "MEMORY": 1_000_000_000},  # larger than any worker: capped, still runs
                {**gpu, "MEMORY": 100_000_000},
            ], backend
            # TaskState.priority is (-priority, generation, graph order): the first input first.
            assert [seen[i][1][0] for i in range(3)] == [0, 1, 2]
            pool.terminate()
    with distributed.Client(scheduler, set_as_default=False) as client:  # declares nothing
        pool, seen = _submit_three(client, "gl")
        assert [seen[i][0] for i in range(3)] == [None, None, None]  # no GPU asked: no hang
        assert [seen[i][1][0] for i in range(3)] == [0, 1, 2]
        results = []
        deadline = time.monotonic() + 30
        while pool.busy and time.monotonic() < deadline:
            results.extend(pool.poll(timeout=1.0))
        assert sorted(r.exit_code for r in results) == [ExitCode.BAD_INPUT] * 3
        pool.close()


def test_task_resources_follow_what_the_workers_declare():
    def workers(*declared: dict) -> dict:
        return {f"tcp://w{i}": {"resources": r, "nthreads": 1} for i, r in enumerate(declared)}

    est = 3_000_000_000
    assert cluster.task_resources({}, est, gpu=True) == {}  # no worker yet: whatever comes
    assert cluster.task_resources(workers({}, {}), est, gpu=True) == {}
    assert cluster.task_resources(workers({"MEMORY": 8e9}, {"MEMORY": 2e9}), est, gpu=False) == {
        "MEMORY": est
    }
    assert cluster.task_resources(workers({"MEMORY": 1e9}, {"MEMORY": 2e9}), est, False) == {
        "MEMORY": 2_000_000_000  # the largest worker's: a big probe runs alone there
    }
    assert cluster.task_resources(workers({"MEMORY": 8e9}, {}), est, gpu=False) == {}  # not all
    # GPU: only where some worker declares one; MEMORY then from those workers alone.
    gpu_and_cpu = workers({"GPU": 1, "MEMORY": 2e9}, {"MEMORY": 64e9})
    assert cluster.task_resources(gpu_and_cpu, est, gpu=True) == {"GPU": 1, "MEMORY": 2e9}
    assert cluster.task_resources(gpu_and_cpu, est, gpu=False) == {"MEMORY": est}
    assert cluster.task_resources(workers({"GPU": 1}, {"MEMORY": 8e9}), est, True) == {"GPU": 1}


def test_jobs_with_cluster_is_a_usage_error_naming_both(tmp_path, capsys, monkeypatch):
    code = main(["bake", "x.exr", "-o", str(tmp_path / "o"), "--cluster", "local:2", "-j", "2"])
    err = capsys.readouterr().err
    assert code == ExitCode.USAGE == 2
    assert err.count("\n") == 1 and "--jobs" in err and "--cluster" in err
    assert not (tmp_path / "o").exists()  # refused before anything started
    # jobs from a config file is the default of local runs: a cluster bake leaves it unused
    # (here it gets as far as the unreachable scheduler: exit 4, not 2).
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", 0.5)
    (tmp_path / "satbake.toml").write_text('[pipeline]\njobs = 3\ncluster = "tcp://127.0.0.1:9"\n')
    config = ["--config", str(tmp_path / "satbake.toml")]
    code = main(["bake", "x.exr", "-o", str(tmp_path / "o"), *config])
    assert code == ExitCode.NO_BACKEND, capsys.readouterr().err
    capsys.readouterr()
    code = main(["bake", "x.exr", "-o", str(tmp_path / "o"), *config, "--jobs", "2"])
    assert code == ExitCode.USAGE and "(tcp://127.0.0.1:9)" in capsys.readouterr().err
