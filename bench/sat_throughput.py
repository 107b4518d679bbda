"""Summed-area-table build throughput of every backend, against a plain copy on the same device.

For each backend (gl: both algorithms), size, encoding and order, on a seeded log-normal RGB
face (float32 ``[N, N, 3]``):

* ``build``: median time to build the table with the face already on the device (GPU backends:
  ``build_on_device``, which waits for the device; CPU: the streaming sweep into preallocated
  storage, with the backend's default threads, or ``reference_table`` for cpu-reference);
* ``orders 1+2+3`` (cpu-fast, when orders 1, 2 and 3 are all measured): one
  ``cpu_fast.build_many_into`` call building the three tables of an encoding, as
  ``CPUBackend.build_many`` does; plans that share the input transform (``paper``: always) are
  fused into one sweep, the others (``wrap``: each order has its own step) are built one after
  another.  ``groups`` says which orders shared a sweep;
* ``copy``: median time of a plain copy of the same float32 array on the same device (GL:
  ``glCopyBufferSubData``, and the ``gl/copy.comp`` shader as ``copy_cs``; CL: buffer-to-buffer
  ``enqueue_copy``; CPU: ``np.copyto`` into a preallocated array), measured in the same run;
* ``ratio`` = build / copy; ``upload`` and ``download`` (host <-> device) are timed separately.

Writes ``bench/results/sat_throughput_<machine>.{json,md}`` (``--tag`` overrides the machine
name) and prints the markdown table.  ``--quick``: 1024^2 only, 3 repeats.

    python bench/sat_throughput.py                          # 1024, 2048, 4096
    python bench/sat_throughput.py --sizes 2048 --backends cl --orders 1,3 --tag pocl-debian
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from satbake.sat.backends import cpu_fast  # noqa: E402
from satbake.sat.backends.cpu import cpu_model  # noqa: E402
from satbake.sat.tables import EncodingPlan, plan_encoding, reference_table  # noqa: E402

BACKENDS = ("cpu-fast", "cpu-reference", "gl-scan", "gl-rd", "cl")
SEED = 20261213


def median_time(fn: Callable[[], Any], repeats: int) -> float:
    """Median wall time of ``repeats`` calls after one untimed warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


class Runner:
    """One backend's device-side steps behind one interface (see each backend's methods)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.backend: Any = None
        if name.startswith("gl"):
            from satbake.sat.backends.gl import GLBackend

            self.backend = GLBackend(algorithm=name.split("-")[1])
        elif name == "cl":
            from satbake.sat.backends.cl import CLBackend

            self.backend = CLBackend()

    def device(self) -> str:
        if self.backend is not None:
            return str(self.backend.device())
        from satbake.sat.backends.cpu import CPUBackend

        return CPUBackend(impl=self.name.split("-")[1]).device()

    def encodings(self) -> tuple[str, ...]:
        return ("paper", "wrap") if self.backend is None else tuple(self.backend.encodings())

    def stage(self, image: np.ndarray) -> tuple[Any, float]:
        if self.backend is None:
            return image, 0.0
        start = time.perf_counter()
        staged = self.backend.upload(image)
        return staged, time.perf_counter() - start

    def copies(self, staged: Any, image: np.ndarray, repeats: int) -> dict[str, float]:
        if self.backend is None:
            dst = np.empty_like(image)
            return {"copy": median_time(lambda: np.copyto(dst, image), repeats)}
        if self.name == "cl":
            return {"copy": _median_of(lambda: self.backend.copy_on_device(staged), repeats)}
        return {
            "copy": _median_of(lambda: self.backend.copy_on_device(staged, "buffer"), repeats),
            "copy_cs": _median_of(lambda: self.backend.copy_on_device(staged, "shader"), repeats),
        }

    def build_many(self, staged: Any, plans: list[EncodingPlan], repeats: int) -> float:
        """Median seconds of one ``build_many_into`` of ``plans`` (cpu-fast only)."""
        outs = [cpu_fast.empty_table(staged, plan) for plan in plans]
        return median_time(lambda: cpu_fast.build_many_into(staged, plans, outs), repeats)

    def build(self, staged: Any, plan: EncodingPlan, repeats: int) -> tuple[float, float]:
        """(median build seconds, download seconds of one result)."""
        if self.name == "cpu-reference":
            return median_time(lambda: reference_table(staged, plan), repeats), 0.0
        if self.backend is None:
            out = cpu_fast.empty_table(staged, plan)
            return median_time(lambda: cpu_fast.build_into(staged, plan, out), repeats), 0.0
        bk = self.backend
        bk.release(bk.build_on_device(staged, plan))  # warm-up: compiles the kernels
        times = []
        table = None
        for _ in range(repeats):
            if table is not None:
                bk.release(table)
            start = time.perf_counter()
            table = bk.build_on_device(staged, plan)
            times.append(time.perf_counter() - start)
        start = time.perf_counter()
        bk.download(table)
        download = time.perf_counter() - start
        bk.release(table)
        return statistics.median(times), download

    def release(self, staged: Any) -> None:
        if self.backend is not None:
            self.backend.release(staged)

    def close(self) -> None:
        if self.backend is not None:
            self.backend.close()


def _median_of(fn: Callable[[], float], repeats: int) -> float:
    fn()
    return statistics.median(fn() for _ in range(repeats))


def machine_info(runners: dict[str, Runner]) -> dict[str, Any]:
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "numpy": np.__version__,
    }
    from satbake.native import build_info

    info["kernels"] = f"compiled for {build_info.ISA or 'default'} by {build_info.COMPILER}"
    for name, runner in runners.items():
        info[f"device_{name}"] = runner.device()
    gl = runners.get("gl-scan") or runners.get("gl-rd")
    info["gl_renderer"] = gl.backend.renderer if gl else None
    cl = runners.get("cl")
    info["cl_device"] = cl.device() if cl else None
    info["ocl_icd_vendors"] = os.environ.get("OCL_ICD_VENDORS")
    return info


def machine_tag(info: dict[str, Any]) -> str:
    renderer = info.get("gl_renderer") or ""
    if renderer and not any(s in renderer.lower() for s in ("llvmpipe", "softpipe", "swrast")):
        base = renderer.split("/")[0]
    else:
        base = re.sub(r"\(r\)|\(tm\)|processor|cpu|@.*", "", info["cpu_model"], flags=re.I)
    slug = re.sub(r"[^a-z0-9]+", "-", base.lower()).strip("-")
    return f"{slug}-{info['cores']}c"


def run(args: argparse.Namespace) -> dict[str, Any]:
    sizes = [int(s) for s in args.sizes.split(",")]
    orders = [int(s) for s in args.orders.split(",")]
    encodings = args.encodings.split(",")
    runners: dict[str, Runner] = {}
    failures: dict[str, str] = {}
    for name in args.backends.split(","):
        try:
            runners[name] = Runner(name)
        except Exception as exc:  # report and go on: a bench run lists what it could measure
            failures[name] = f"{type(exc).__name__}: {exc}"
            print(f"[bench] {name} unavailable: {failures[name]}", file=sys.stderr)
    rows = []
    load_before = os.getloadavg()
    started = time.perf_counter()
    for size in sizes:
        image = np.random.default_rng(SEED + size).lognormal(0.0, 1.0, (size, size, args.channels))
        image = image.astype(np.float32)
        plans = {(e, o): plan_encoding(image, o, e) for e in encodings for o in orders}
        for name, runner in runners.items():
            repeats = args.repeats
            if name == "cpu-reference":
                if size > args.reference_max:
                    continue
                repeats = 1
            elif name == "gl-rd":
                repeats = min(repeats, 3)
            staged, upload = runner.stage(image)
            try:
                copies = runner.copies(staged, image, repeats)
                for (encoding, order), plan in plans.items():
                    if encoding not in runner.encodings():
                        continue
                    build, download = runner.build(staged, plan, repeats)
                    row = {
                        "backend": name,
                        "size": size,
                        "channels": args.channels,
                        "encoding": encoding,
                        "bits": plan.bits,
                        "order": order,
                        "build_ms": build * 1e3,
                        **{f"{k}_ms": v * 1e3 for k, v in copies.items()},
                        "ratio": build / copies["copy"],
                        "upload_ms": upload * 1e3,
                        "download_ms": download * 1e3,
                        "mtexel_per_s": size * size / build / 1e6,
                        "repeats": repeats,
                    }
                    if name == "cpu-fast":
                        row["threads"] = cpu_fast.threads_for(plan, cpu_fast.default_threads())
                    rows.append(row)
                    print(
                        f"[bench] {name:13s} {size:5d} {encoding:5s} o{order}: "
                        f"{row['build_ms']:9.2f} ms  copy {row['copy_ms']:8.2f} ms  "
                        f"x{row['ratio']:.2f}",
                        file=sys.stderr,
                        flush=True,
                    )
                if name == "cpu-fast" and set(orders) >= {1, 2, 3}:
                    for encoding in encodings:
                        many = [plans[encoding, o] for o in (1, 2, 3)]
                        build = runner.build_many(staged, many, repeats)
                        groups = [[many[i].order for i in g] for g in cpu_fast.groups(many)]
                        rows.append(
                            {
                                "backend": name,
                                "size": size,
                                "channels": args.channels,
                                "encoding": encoding,
                                "bits": "+".join(str(p.bits) for p in many),
                                "order": "1+2+3",
                                "groups": groups,
                                "build_ms": build * 1e3,
                                **{f"{k}_ms": v * 1e3 for k, v in copies.items()},
                                "ratio": build / copies["copy"],
                                "upload_ms": 0.0,
                                "download_ms": 0.0,
                                "mtexel_per_s": size * size / build / 1e6,
                                "repeats": repeats,
                            }
                        )
                        print(
                            f"[bench] {name:13s} {size:5d} {encoding:5s} o1+2+3 {groups}: "
                            f"{build * 1e3:9.2f} ms  x{build / copies['copy']:.2f}",
                            file=sys.stderr,
                            flush=True,
                        )
            finally:
                runner.release(staged)
    info = machine_info(runners)
    info["load_average_before"] = [round(x, 2) for x in load_before]
    info["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    info["wall_s"] = round(time.perf_counter() - started, 1)
    for runner in runners.values():
        runner.close()
    return {
        "machine": info,
        "config": {**vars(args), "seed": SEED, "image": "log-normal(0, 1) RGB float32"},
        "unavailable": failures,
        "results": rows,
        "summary": summarise(rows),
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The targets: CPU order 1 <= 2x copy, orders 1+2+3 <= 6x; gl scan >= 10x rd at 2048.

    ``orders123_ratio`` is the measured ``build_many`` of the three orders where there is one
    (cpu-fast), else the sum of the three separate builds; ``orders123_separate_ratio`` is
    always that sum.
    """
    out: dict[str, Any] = {"cpu": {}, "gl_scan_vs_rd_2048": {}}
    by = {(r["backend"], r["size"], r["encoding"], r["order"]): r for r in rows}
    cpu_names = ("cpu-fast", "cl") if any(r["backend"] == "cl" for r in rows) else ("cpu-fast",)
    for (backend, size, encoding, order), r in by.items():
        if backend in cpu_names and order == 1:
            total = [by.get((backend, size, encoding, o)) for o in (1, 2, 3)]
            entry = {"order1_ratio": r["ratio"], "order1_target_met": r["ratio"] <= 2.0}
            if all(total):
                separate = sum(t["build_ms"] for t in total if t) / r["copy_ms"]
                many = by.get((backend, size, encoding, "1+2+3"))
                ratio = many["ratio"] if many else separate
                entry.update(orders123_ratio=ratio, orders123_target_met=ratio <= 6.0)
                entry.update(orders123_separate_ratio=separate)
                if many:
                    entry.update(orders123_groups=many["groups"])
            out["cpu"][f"{backend}/{size}/{encoding}"] = entry
        if backend == "gl-rd" and size == 2048 and ("gl-scan", size, encoding, order) in by:
            speedup = r["build_ms"] / by["gl-scan", size, encoding, order]["build_ms"]
            out["gl_scan_vs_rd_2048"][f"{encoding}/o{order}"] = {
                "speedup": speedup,
                "target_met": speedup >= 10.0,
            }
    return out


def markdown(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        "# SAT build throughput",
        "",
        f"Machine: {m['cpu_model']}, {m['cores']} cores, {m['platform']}; "
        f"GL: {m.get('gl_renderer')}; CL: {m.get('cl_device')}; numpy {m['numpy']}, "
        f"kernels {m.get('kernels', 'numba ' + str(m.get('numba')))}. "
        f"Load average before / after: {m['load_average_before']} / "
        f"{m['load_average_after']} (1, 5, 15 min; other jobs share this machine); "
        f"{m['wall_s']} s in all.",
        "",
        "Median of repeats, face on the device; `ratio` = build / plain copy of the same float32 "
        "RGB face on the same device (GL: buffer copy; `copy_cs`: copy compute shader). "
        "cpu-fast order `1+2+3`: one `build_many_into` of the three orders, timed in the same "
        "run; `sweeps` lists the orders that shared one sweep of the image.",
        "",
        "| backend | size | encoding | order | build ms | copy ms | ratio | Mtexel/s | upload ms "
        "| download ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["results"]:
        enc = r["encoding"] + (f"{r['bits']}" if r["encoding"] == "wrap" else "")
        if "groups" in r:
            enc += " (sweeps " + ", ".join("+".join(map(str, g)) for g in r["groups"]) + ")"
        copy = f"{r['copy_ms']:.2f}" + (f" (cs {r['copy_cs_ms']:.2f})" if "copy_cs_ms" in r else "")
        lines.append(
            f"| {r['backend']} | {r['size']} | {enc} | {r['order']} | {r['build_ms']:.2f} | "
            f"{copy} | {r['ratio']:.2f} | {r['mtexel_per_s']:.0f} | {r['upload_ms']:.1f} | "
            f"{r['download_ms']:.1f} |"
        )
    s = report["summary"]
    lines += ["", "## Targets", ""]
    for key, e in s["cpu"].items():
        text = f"- {key}: order 1 = {e['order1_ratio']:.2f}x copy (target <= 2: "
        text += f"{'met' if e['order1_target_met'] else 'NOT met'})"
        if "orders123_ratio" in e:
            text += f"; orders 1+2+3 = {e['orders123_ratio']:.2f}x copy (target <= 6: "
            text += f"{'met' if e['orders123_target_met'] else 'NOT met'}"
            if "orders123_groups" in e:
                text += "; one build_many call; separate builds sum to "
                text += f"{e['orders123_separate_ratio']:.2f}x"
            text += ")"
        lines.append(text)
    for key, e in s["gl_scan_vs_rd_2048"].items():
        lines.append(
            f"- gl scan vs rd at 2048, {key}: {e['speedup']:.1f}x faster (target >= 10: "
            f"{'met' if e['target_met'] else 'NOT met'})"
        )
    if report["unavailable"]:
        lines += [
            "",
            "Unavailable: " + "; ".join(f"{k}: {v}" for k, v in report["unavailable"].items()),
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="1024,2048,4096", help="comma-separated face sizes")
    parser.add_argument("--backends", default=",".join(BACKENDS))
    parser.add_argument("--orders", default="1,2,3")
    parser.add_argument("--encodings", default="paper,wrap")
    parser.add_argument("--channels", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--reference-max", type=int, default=2048, help="largest cpu-reference size"
    )
    parser.add_argument("--quick", action="store_true", help="1024 only, 3 repeats")
    parser.add_argument("--tag", default=None, help="machine name in the output file names")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results"))
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.repeats = "1024", 3
    report = run(args)
    text = markdown(report)
    print(text)
    if not args.no_write:
        tag = args.tag or machine_tag(report["machine"])
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"sat_throughput_{tag}.json").write_text(json.dumps(report, indent=2) + "\n")
        (out / f"sat_throughput_{tag}.md").write_text(text)
        print(f"[bench] wrote {out}/sat_throughput_{tag}.{{json,md}}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
