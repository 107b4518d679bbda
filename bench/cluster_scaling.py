"""Probes per second against Dask worker count (issue #19), beside the local batch.

A batch of small probes (the shared probes downsampled to 128 x 64, each scaled by its own seeded
gain, so the content cache never answers one probe with another's result) is baked into a fresh
OUT by ``satbake.service.batch.bake_many`` with ``--jobs`` 1 and 2, and by
``satbake.service.cluster`` on a ``distributed.LocalCluster`` of 1 and 2 single-threaded worker
processes (started before the clock, and reported separately: a farm's workers are already
running).  Each row is the median
of ``--repeat`` runs.  Printed and written to ``bench/results/cluster_scaling.{md,json}``.

    .venv/bin/python bench/cluster_scaling.py                  # 2-core default: 1 and 2
    .venv/bin/python bench/cluster_scaling.py --workers 1,2,4,8 --probes 96
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, SHARED_PROBES, log, machine_info, machine_line, write_json

SEED = 20261219


def make_probes(folder: Path, count: int) -> list[Path]:
    import numpy as np
    import OpenImageIO as oiio

    rng = np.random.default_rng(SEED)
    sources = []
    for path in sorted(SHARED_PROBES.glob("*.exr")):
        small = oiio.ImageBufAlgo.resize(
            oiio.ImageBuf(str(path)), roi=oiio.ROI(0, 128, 0, 64, 0, 1)
        )
        sources.append(small.get_pixels(oiio.FLOAT)[:, :, :3])
    if not sources:
        raise SystemExit(f"no shared probes in {SHARED_PROBES}")
    made = []
    for i in range(count):
        pixels = sources[i % len(sources)] * rng.uniform(0.25, 4.0, size=3).astype(np.float32)
        path = folder / f"p{i:03d}.exr"
        out = oiio.ImageOutput.create(str(path))
        assert out.open(str(path), oiio.ImageSpec(128, 64, 3, oiio.FLOAT)), oiio.geterror()
        out.write_image(np.ascontiguousarray(pixels))
        out.close()
        made.append(path)
    return made


def _row(runner: str, workers: int, wall: float, probes: int, **extra: float) -> dict[str, Any]:
    """One result: the runner, its workers, median wall time and probes per second."""
    return {"runner": runner, "workers": workers, "seconds": wall, "probes_per_s": probes / wall,
            **extra}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", default="1,2", help="worker counts (default 1,2)")
    parser.add_argument("--probes", type=int, default=48, help="probes per batch (48)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per row; the median (3)")
    parser.add_argument("--face-size", type=int, default=64, help="face size (64)")
    parser.add_argument("--name", default="cluster_scaling", help="results file stem")
    args = parser.parse_args()

    import distributed

    from satbake.service import batch, cluster
    from satbake.settings import Settings

    settings = Settings(
        face_size=args.face_size, backend="cpu", orders=(1, 2), outputs=("faces", "sat")
    )
    counts = [int(x) for x in args.workers.split(",") if x]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="satbake-bench-") as scratch:
        root = Path(scratch)
        (root / "in").mkdir()
        probes = make_probes(root / "in", args.probes)
        run = 0

        def timed(bake: Any) -> float:
            nonlocal run
            seconds = []
            for _ in range(args.repeat):
                run += 1
                out = root / f"out{run}"
                start = time.perf_counter()
                results = bake(out)
                seconds.append(time.perf_counter() - start)
                assert all(r.ok for r in results), [r.error for r in results if not r.ok]
            return statistics.median(seconds)

        for jobs in counts:
            log(f"local --jobs {jobs}")
            wall = timed(
                lambda out, jobs=jobs: batch.bake_many(
                    probes, out, settings, jobs=jobs, cache_dir=out / ".satbake-cache"
                )
            )
            rows.append(_row("local", jobs, wall, len(probes)))
        for workers in counts:
            log(f"cluster local:{workers}")
            start = time.perf_counter()
            with (
                distributed.LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",
                    silence_logs=logging.ERROR,
                ) as local,
                distributed.Client(local) as client,
            ):
                startup = time.perf_counter() - start
                wall = timed(
                    lambda out, client=client: cluster.bake_cluster(
                        probes, out, settings, client=client, cache_dir=out / ".satbake-cache"
                    )
                )
            rows.append(_row("dask", workers, wall, len(probes), cluster_start_s=startup))
    info = machine_info()
    data = {
        "machine": info,
        "probes": args.probes,
        "probe_size": [128, 64],
        "settings": settings.to_dict(),
        "repeat": args.repeat,
        "rows": rows,
    }
    lines = [
        "# Cluster scaling: probes per second against workers",
        "",
        f"Machine: {machine_line(info)}.",
        "",
        f"{args.probes} probes of 128 x 64 (shared probes, seeded gains), face size "
        f"{args.face_size}, orders 1-2, outputs faces + sat, CPU backend, fresh OUT and cache per "
        f"run; median of {args.repeat}. Dask: `distributed.LocalCluster`, 1 thread per worker "
        "process, started before the clock (its start-up in the last column). Written by "
        "`bench/cluster_scaling.py`.",
        "",
        "| runner | workers | seconds | probes / s | cluster start (s) |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for row in rows:
        start_s = f"{row['cluster_start_s']:.2f}" if "cluster_start_s" in row else "-"
        lines.append(
            f"| {row['runner']} | {row['workers']} | {row['seconds']:.2f} | "
            f"{row['probes_per_s']:.1f} | {start_s} |"
        )
    text = "\n".join(lines) + "\n"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{args.name}.md").write_text(text)
    write_json(RESULTS / f"{args.name}.json", data)
    print(text)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    raise SystemExit(main())
