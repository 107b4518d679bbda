"""``satbake bake --cluster`` with probes and OUT on fsspec stores (``memory://``, ``file://``).

Guards against: a store bake that differs from a local one by a byte, a worker killed while it
uploads leaving a partial ``OUT/<name>/`` on the store (or a retry that does not publish it
whole), a probe in the store's cache baked again, two batches racing on one store OUT baking a
probe twice, and a bad URL failing the others or failing without naming itself.

``memory://`` is per process, so its tests run on a ``LocalCluster`` of worker threads in this
process (``processes=False``); the ``file://`` tests on worker processes.  Both go through the
one store code path (``satbake.service.stores``) that ``s3://`` takes (s3fs is not installed
here).  The figures these tests measure are in docs/distributed.md.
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
import fsspec
import pytest
from satbake_cli import main

from satbake.errors import ExitCode
from satbake.service import cluster
from tests.helpers import store_faults
from tests.helpers.dask_tasks import (
    SMALL_FLAGS,
    SMALL_SETTINGS,
    small_probes,
    worker_processes,
)
from tests.helpers.store_trees import hidden, local_tree, store_tree

FLAGS, SETTINGS = SMALL_FLAGS, SMALL_SETTINGS
PROBES = 8


@pytest.fixture(scope="module")
def threads():
    """2 worker threads in this process (memory:// is per process): the scheduler address."""
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0", silence_logs=50
    ) as local:
        yield local.scheduler_address


@pytest.fixture(scope="module")
def processes():
    with worker_processes() as local:
        yield local.scheduler_address


@pytest.fixture(scope="module")
def probes(tmp_path_factory) -> list[Path]:
    return small_probes(tmp_path_factory.mktemp("probes"), PROBES)


@pytest.fixture(scope="module")
def local(probes, tmp_path_factory) -> dict[str, object]:
    """The tree of the same batch baked locally (``--jobs 1``)."""
    out = tmp_path_factory.mktemp("local") / "out"
    assert main(["bake", *map(str, probes), "-o", str(out), "--jobs", "1", "-q", *FLAGS]) == 0
    return local_tree(out)


def _memory_probes(bucket: str, probes: list[Path]) -> list[str]:
    fs = fsspec.filesystem("memory")
    urls = [f"memory://{bucket}/probes/{p.name}" for p in probes]
    for url, probe in zip(urls, probes, strict=True):
        fs.pipe_file(url, probe.read_bytes())
    return urls


def _bake(capsys, *args: str) -> tuple[int, dict, str]:
    code = main(["bake", *args, "--json"])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def test_a_memory_batch_is_byte_identical_to_a_local_one(threads, probes, local, capsys):
    _memory_probes("same", probes)
    start = time.perf_counter()
    code, summary, _ = _bake(
        capsys,
        "memory://same/probes/*.exr",
        "-o",
        "memory://same/ibl",
        "--cluster",
        threads,
        *FLAGS,
    )
    seconds = time.perf_counter() - start
    assert code == ExitCode.OK, summary
    assert [r["probe"] for r in summary["results"]] == [
        f"memory://same/probes/{p.name}" for p in probes
    ]  # the glob, expanded by the store's own glob, in order
    assert summary["summary"]["baked"] == PROBES
    assert summary["results"][0]["manifest"] == "memory://same/ibl/p00/manifest.json"
    assert store_tree("memory://same/ibl") == local
    assert not hidden("memory://same/ibl")
    print(f"\nmemory:// {PROBES} probes on 2 threads: {seconds:.2f} s", file=sys.stderr)
    # Again: every probe is found on the store, published and whole.
    code, again, _ = _bake(
        capsys,
        "memory://same/probes/*.exr",
        "-o",
        "memory://same/ibl",
        "--cluster",
        threads,
        *FLAGS,
    )
    assert code == ExitCode.OK and again["summary"]["unchanged"] == PROBES


def test_a_file_url_batch_on_worker_processes_is_byte_identical(
    processes, probes, local, tmp_path, capsys
):
    source = f"file://{probes[0].parent}/*.exr"
    out = f"file://{tmp_path}/ibl"
    start = time.perf_counter()
    code, summary, _ = _bake(capsys, source, "-o", out, "--cluster", processes, *FLAGS)
    seconds = time.perf_counter() - start
    assert code == ExitCode.OK, summary
    assert summary["summary"]["baked"] == PROBES and summary["summary"]["workers"] == 2
    assert store_tree(out) == local
    assert local_tree(tmp_path / "ibl") == local  # the same folder, read as a local one
    assert not hidden(out)
    print(f"\nfile:// {PROBES} probes on 2 processes: {seconds:.2f} s", file=sys.stderr)


def test_a_worker_killed_mid_upload_publishes_nothing_partial_and_the_retry_is_whole(
    probes, local, tmp_path
):
    out = tmp_path / "out"
    urls = [f"file://{p}" for p in probes[:4]]
    killed: list[int] = []
    seen: list[str] = []
    half: list[bool] = []
    # Every publication sleeps 1.5 s after its first file, its staging prefix half written.
    with worker_processes(**store_faults.env(slow=1.5)) as cl, distributed.Client(cl) as client:
        results: list = []
        errors: list[BaseException] = []

        def batch() -> None:
            try:
                results.extend(
                    cluster.bake_cluster(
                        urls,
                        f"file://{out}",
                        SETTINGS,
                        client=client,
                        cache_dir=f"file://{out}/.satbake-cache",
                    )
                )
            except BaseException as exc:  # reported below
                errors.append(exc)

        runner = threading.Thread(target=batch)
        runner.start()
        deadline = time.monotonic() + 30
        while not killed and time.monotonic() < deadline:
            for staging in out.glob(".p*.partial"):
                if not any(staging.iterdir()):
                    continue
                name = staging.name[1:].split(".")[0]  # .p00.<batch>-<random>.partial
                processing = client.processing()
                keys = {str(k) for tasks in processing.values() for k in tasks}
                key = next(k for k in keys if k.endswith(f"-{int(name[1:])}"))
                worker = next(w for w, tasks in processing.items() if key in map(str, tasks))
                pid = client.run(os.getpid, workers=[worker])[worker]
                seen.append(name)
                half.append(not (out / name).exists())  # only in staging
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.02)
        runner.join(timeout=60)
        assert not runner.is_alive() and not errors, errors
    assert killed, "no upload was caught in the middle"
    assert half == [True]
    assert [r.ok for r in results] == [True] * 4, [r.error for r in results]
    assert not hidden(f"file://{out}")  # the dead worker's staging and claim: swept
    assert store_tree(f"file://{out}") == {
        k: v for k, v in local.items() if k.split("/")[0] in {f"p0{i}" for i in range(4)}
    }
    assert (out / seen[0] / "manifest.json").is_file()


def test_a_probe_in_the_stores_cache_is_not_baked_again(threads, probes, capsys):
    urls = _memory_probes("cached", probes[:3])
    code, first, _ = _bake(capsys, *urls, "-o", "memory://cached/ibl", "--cluster", threads, *FLAGS)
    assert code == ExitCode.OK and first["summary"]["baked"] == 3
    fs = fsspec.filesystem("memory")
    fs.rm("memory://cached/ibl/p01", recursive=True)  # the published bake goes; its entry stays
    code, second, _ = _bake(
        capsys, *urls, "-o", "memory://cached/ibl", "--cluster", threads, *FLAGS
    )
    assert code == ExitCode.OK
    assert [r["outcome"] for r in second["results"]] == ["unchanged", "reused", "unchanged"]
    manifest = json.loads(fs.cat_file("memory://cached/ibl/p01/manifest.json"))
    assert manifest["cache"]["outcome"] == "reused"
    assert manifest["input"]["path"] == urls[1]


def test_two_batches_racing_on_one_store_out_publish_each_probe_once(
    processes, probes, local, tmp_path
):
    out = f"file://{tmp_path}/out"
    urls = [f"file://{p}" for p in probes]
    outcomes: list[list[str]] = [[], []]

    def batch(slot: int) -> None:
        with distributed.Client(processes, set_as_default=False) as client:
            results = cluster.bake_cluster(
                urls, out, SETTINGS, client=client, cache_dir=f"{out}/.satbake-cache"
            )
            outcomes[slot] = [r.outcome if r.ok else r.error for r in results]

    runners = [threading.Thread(target=batch, args=(slot,)) for slot in (0, 1)]
    for runner in runners:
        runner.start()
    for runner in runners:
        runner.join(timeout=60)
    assert all(outcomes), outcomes
    # Each probe baked by one batch; the other waited on its claim and found its result.
    for first, second in zip(*outcomes, strict=True):
        assert sorted([first, second]) in (["baked", "reused"], ["baked", "unchanged"])
    assert store_tree(out) == local
    assert not hidden(out)
    print(f"\nrace outcomes: {outcomes}", file=sys.stderr)


def test_a_bad_url_fails_its_probe_in_one_line_and_the_others_bake(threads, probes, capsys):
    good = _memory_probes("bad", probes[:2])
    missing = "memory://bad/probes/missing.exr"
    unknown = "nosuchstore://bucket/x.exr"
    code, summary, err = _bake(
        capsys,
        good[0],
        missing,
        unknown,
        good[1],
        "-o",
        "memory://bad/ibl",
        "--cluster",
        threads,
        *FLAGS,
    )
    assert code == ExitCode.PARTIAL
    failed = {r["probe"]: r for r in summary["results"] if not r["ok"]}
    assert sorted(failed) == sorted([missing, unknown])
    for url, result in failed.items():
        assert result["exit_code"] == ExitCode.BAD_INPUT
        assert result["error"].startswith(f"{url}: cannot read") and "\n" not in result["error"]
        assert f"satbake: error: {result['error']}\n" in err
    assert sorted(r["probe"] for r in summary["results"] if r["ok"]) == good
    code, _, _ = _bake(capsys, missing, "-o", "memory://bad/ibl", "--cluster", threads, *FLAGS)
    assert code == ExitCode.BAD_INPUT  # every probe bad: 3


def test_a_local_bake_takes_urls_in_process_and_a_store_cache_dir_is_refused(
    probes, local, tmp_path, capsys
):
    urls = _memory_probes("inproc", probes[:2])
    code = main(["bake", *urls, "-o", "memory://inproc/ibl", "-q", *FLAGS])
    assert code == ExitCode.OK
    assert store_tree("memory://inproc/ibl") == {
        k: v for k, v in local.items() if k.split("/")[0] in ("p00", "p01")
    }
    # URL probes into a local OUT: fetched, then the local bake publishes by rename.
    assert main(["bake", urls[0], "-o", str(tmp_path / "o"), "-q", *FLAGS]) == ExitCode.OK
    assert local_tree(tmp_path / "o") == {k: v for k, v in local.items() if k.startswith("p00/")}
    code = main(["bake", urls[0], "-o", "memory://inproc/x", "--cache-dir", str(tmp_path), *FLAGS])
    assert code == ExitCode.USAGE
    assert capsys.readouterr().err.count("\n") == 1
