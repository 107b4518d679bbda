"""Numerical stability of the summed-area-table encodings on every backend.

For each test face (one dual-paraboloid face, luminance, median 1: a shared probe background or a
synthetic one, plus a hard-edged sun of radiance ``DR`` (the nominal dynamic range, peak / median)
and 0.5 degrees radius), each order 1-3 and each kernel width, a table is built per encoding and
backend and filtered (float64 decode, :meth:`satbake.sat.tables.SatTable.sample`), and compared with
the float64 direct convolution (:func:`bench._common.direct_lines`).  Encodings:

``float32``  a float32 table without offset (``paper`` plan with offset 0; emulated here, not a
             satbake encoding);
``paper``    float32 with the face-mean offset (Hensley et al.);
``float64``  float64 with the mean offset (CPU reference backend only);
``wrap``     integers modulo 2^64 (orders 1-2) or 2^128 (order 3): satbake's default;
``wrap-n8``  ``wrap`` planned as the pipeline plans its SAT outputs: one table per order for all
             widths up to N/8 (read here at the widths <= N/8).

Every table except ``wrap-n8`` is planned and padded for the width it is read at (``max_width``
= w, ``P = n (w + 1) / 2 + 1``), as satbake's chains plan each level.  The error is evaluated at
every texel of 16 face rows and 16 face columns (through the sun, its edges, the face borders,
and seeded random ones), or at every face texel for N <= 128.  Reported per table and width: max,
p99 and median of ``|F - F_ref| / F_ref``.

Writes ``stability.{md,json}`` and ``stability_{dr,size,backends}.png`` to ``--out`` (default
``bench/results``).  ``--quick``: 64 and 256 texels, two backgrounds, two dynamic ranges, three
widths, CPU backends only (about 30 s).

    python bench/stability.py            # full grid, about 5 minutes on 2 cores
    python bench/stability.py --quick --out /tmp/stab
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as bc

from satbake.sat.tables import (
    EncodingPlan,
    SatTable,
    direct_filter,
    plan_encoding,
)
from satbake.settings import padding_for

SEED = 20261213
ENCODING_LABELS = ("float32", "paper", "float64", "wrap", "wrap-n8")
BACKENDS = ("cpu-fast", "cpu-reference", "gl-scan", "gl-rd", "cl")
BACKEND_ENCODINGS = {
    "cpu-fast": ("float32", "paper", "wrap", "wrap-n8"),
    "cpu-reference": ("float64",),
    "gl-scan": ("float32", "paper", "wrap"),
    "gl-rd": ("float32", "paper"),
    "cl": ("float32", "paper", "wrap"),
}
SYNTHETIC = ("sky", "corner")
SUN_DEGREES = 0.5
SUN_ST = (0.3, -0.2)  # sun centre on the front face for every background but "corner"
TARGET_RATIO = 1000.0
TARGET_MAX = 1e-5
LINES = 16  # rows and as many columns per face
FULL_FACE_MAX = 128  # evaluate every face texel up to this size


@dataclass(frozen=True)
class Grid:
    """What to run: the DR sweep at one size, the size sweep at a few (background, DR)."""

    dr_size: int
    dr_backgrounds: tuple[str, ...]
    drs: tuple[float, ...]
    sizes: tuple[int, ...]
    size_backgrounds: tuple[str, ...]
    size_drs: tuple[float, ...]
    orders: tuple[int, ...]
    base_widths: tuple[int, ...]
    max_size: dict[str, int]
    large: int = 1 << 30  # above this size: only large_drs and large_widths (time budget)
    large_drs: tuple[float, ...] = ()
    large_widths: tuple[int, ...] = ()

    def drs_at(self, size: int) -> tuple[float, ...]:
        return self.large_drs if size > self.large else self.size_drs

    def cases(self) -> list[tuple[str, float, int]]:
        """Unique (background, DR, size) cases of both sweeps, size-major."""
        out = {(b, d, self.dr_size) for b in self.dr_backgrounds for d in self.drs}
        out |= {
            (b, d, n) for b in self.size_backgrounds for n in self.sizes for d in self.drs_at(n)
        }
        return sorted(out, key=lambda c: (c[2], c[0], c[1]))

    def widths(self, size: int) -> list[int]:
        """Kernel widths from 3 texels to N/4."""
        quarter = size // 4
        base = self.large_widths if size > self.large else self.base_widths
        return sorted({w for w in base if w < quarter} | {quarter})


FULL = Grid(
    dr_size=256,
    dr_backgrounds=("bpy_world_sunrise", "bpy_world_courtyard", "pmndrs_warehouse", *SYNTHETIC),
    drs=(1.0, 1e2, 1e4, 1e6, 1e8),
    sizes=(64, 128, 256, 512, 1024, 2048, 4096),
    size_backgrounds=("bpy_world_sunrise", "corner"),
    size_drs=(1e4, 1e8),
    orders=(1, 2, 3),
    base_widths=(3, 5, 17, 65, 257),
    max_size={"cpu-fast": 4096, "cpu-reference": 2048, "gl-scan": 2048, "gl-rd": 256, "cl": 2048},
    large=1024,
    large_drs=(1e8,),
    large_widths=(3, 5, 65),
)
QUICK = Grid(
    dr_size=256,
    dr_backgrounds=("bpy_world_courtyard", "corner"),
    drs=(1e4, 1e8),
    sizes=(64, 256),
    size_backgrounds=("bpy_world_courtyard", "corner"),
    size_drs=(1e4, 1e8),
    orders=(1, 2, 3),
    base_widths=(3, 5),
    max_size={"cpu-fast": 256, "cpu-reference": 256, "gl-scan": 256, "gl-rd": 256, "cl": 256},
)


def open_backends(names: list[str], failures: dict[str, str]) -> dict[str, Any]:
    """Open each named backend; record the ones that cannot start."""
    from satbake.sat.backends.cpu import CPUBackend

    def make(name: str) -> Any:
        if name.startswith("cpu"):
            return CPUBackend(impl=name.split("-")[1])
        if name.startswith("gl"):
            from satbake.sat.backends.gl import GLBackend

            return GLBackend(algorithm=name.split("-")[1])
        from satbake.sat.backends.cl import CLBackend

        return CLBackend()

    opened = {}
    for name in names:
        bk = bc.run_guarded(make, name, failures, name)
        if bk is not None:
            opened[name] = bk
    return opened


def background(name: str, size: int, padding: int, seed: int) -> np.ndarray:
    if name == "sky":
        return bc.sky_face(size, padding, seed)
    if name == "corner":
        return bc.corner_face(size, padding, seed)
    return bc.probe_face(name, size, padding)


def sun_centre(name: str, size: int, padding: int, radius: float) -> tuple[int, int]:
    """Table (row, col) of the sun centre: the top-left corner of the face for ``corner`` (every
    later table entry carries its energy), else ``SUN_ST`` on the face."""
    if name == "corner":
        k = padding + math.ceil(max(radius, 0.5))
        return k, k
    s, t = SUN_ST
    return (
        round(padding + (t + 1.0) * size / 2.0 - 0.5),
        round(padding + (s + 1.0) * size / 2.0 - 0.5),
    )


def eval_lines(
    size: int, padding: int, centre: tuple[int, int], radius: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Face rows and columns to evaluate: through the sun and its edges, the borders, random."""
    if size <= FULL_FACE_MAX:
        return np.arange(size), np.zeros(0, dtype=np.int64)
    rng = np.random.default_rng(seed)
    reach = math.ceil(max(radius, 0.5)) + 1

    def pick(c: int) -> np.ndarray:
        face_c = c - padding
        chosen = {0, size - 1, size // 2}
        chosen |= {k for k in (face_c - reach, face_c, face_c + reach) if 0 <= k < size}
        while len(chosen) < LINES:
            chosen.add(int(rng.integers(0, size)))
        return np.array(sorted(chosen))

    return pick(centre[0]), pick(centre[1])


def make_plan(label: str, image: np.ndarray, order: int, width: int) -> EncodingPlan:
    if label == "float32":
        return EncodingPlan("paper", order, np.zeros(image.shape[-1]), max_width=width)
    encoding = {"paper": "paper", "float64": "float64", "wrap": "wrap", "wrap-n8": "wrap"}[label]
    return plan_encoding(image, order, encoding, width)


def evaluate(
    table: SatTable, texels: tuple[np.ndarray, np.ndarray], width: int, ref: np.ndarray
) -> dict[str, float]:
    got = table.sample(texels[0], texels[1], width)[:, 0]
    stats = bc.relative_stats(got, ref)
    if table.encoding == "wrap":
        assert table.plan.step is not None
        # |F_hat - F| <= step / 2 (+ the float64 decode and the reference's own rounding)
        limit = float(table.plan.step[0]) / 2 + 1e-12 * float(np.max(np.abs(ref)))
        stats["within_bound"] = stats["max_abs"] <= limit
    return stats


def run_case(
    grid: Grid,
    backends: dict[str, Any],
    bg: str,
    dr: float,
    size: int,
    rows: list[dict[str, Any]],
    failures: dict[str, str],
    cache: dict[tuple[str, int], np.ndarray] | None = None,
) -> None:
    """Every order, width, encoding and backend of one (background, DR, size)."""
    started = time.perf_counter()
    widths = grid.widths(size)
    p_max = padding_for(max(grid.orders), max(widths))
    seed = SEED + size
    cache = {} if cache is None else cache
    if (bg, size) not in cache:  # cases come sorted by (size, background): keep only the last
        cache.clear()
        cache[bg, size] = bc.normalise(background(bg, size, p_max, seed), size, p_max)
    base = cache[bg, size]
    radius = bc.sun_radius_texels(size, SUN_DEGREES)
    centre = sun_centre(bg, size, p_max, radius)
    face = bc.add_sun(base, centre, radius, dr)
    inner = face[p_max : p_max + size, p_max : p_max + size]
    dr_effective = float(face.max() / np.median(inner))
    lines = eval_lines(size, p_max, centre, radius, seed)
    active = {k: b for k, b in backends.items() if size <= grid.max_size.get(k, 0)}
    common = {"background": bg, "dr": dr, "dr_effective": dr_effective, "size": size}
    for order in grid.orders:
        n8_table = None
        n8_width = max(1, size // 8)
        p8 = padding_for(order, n8_width)
        if "cpu-fast" in active:
            img8 = np.ascontiguousarray(bc.crop(face, p_max, p8)[..., None], dtype=np.float32)
            n8_table = active["cpu-fast"].build(img8, make_plan("wrap-n8", img8, order, n8_width))
        for width in widths:
            pad = padding_for(order, width)
            img32 = np.ascontiguousarray(bc.crop(face, p_max, pad)[..., None], dtype=np.float32)
            if size <= FULL_FACE_MAX:
                jj, ii = np.mgrid[0:size, 0:size]
                full = direct_filter(img32.astype(np.float64), order, width)[..., 0]
                ref = full[jj + pad, ii + pad].ravel()
                texel_face = (jj.ravel(), ii.ravel())
            else:
                r_out, c_out = bc.direct_lines(img32[..., 0], order, width, pad, *lines)
                ref = np.concatenate([r_out.ravel(), c_out.ravel()])
                r, c = bc.lines_to_texels(*lines, size, 0)
                texel_face = (r, c)
            texels = (texel_face[0] + pad, texel_face[1] + pad)
            wrap_ref: tuple[np.ndarray, dict[str, float]] | None = None
            for name, bk in active.items():
                for label in BACKEND_ENCODINGS[name]:
                    if label == "wrap-n8":
                        if n8_table is None or width > n8_width:
                            continue
                        t8 = (texel_face[0] + p8, texel_face[1] + p8)
                        stats = evaluate(n8_table, t8, width, ref)
                        rows.append(
                            {**common, "order": order, "width": width, "encoding": label}
                            | {"backend": name, "build_ms": n8_table.timings["build_s"] * 1e3}
                            | {"table_size": n8_table.size, "max_width": n8_width, **stats}
                        )
                        continue
                    what = f"{name}/{label}/{bg}/{dr:g}/{size}/o{order}/w{width}"
                    plan = make_plan(label, img32, order, width)
                    start = time.perf_counter()
                    table = bc.run_guarded(bk.build, what, failures, img32, plan)
                    build_ms = (time.perf_counter() - start) * 1e3
                    if table is None:
                        continue
                    row: dict[str, Any] = {**common, "order": order, "width": width}
                    row |= {"encoding": label, "backend": name, "build_ms": build_ms}
                    row |= {"table_size": table.size, "max_width": width}
                    if label == "wrap" and wrap_ref is not None:
                        identical = bool(np.array_equal(table.data, wrap_ref[0]))
                        row["identical_to_cpu_fast"] = identical
                        stats = (
                            dict(wrap_ref[1]) if identical else evaluate(table, texels, width, ref)
                        )
                    else:
                        stats = evaluate(table, texels, width, ref)
                        if label == "wrap" and name == "cpu-fast":
                            wrap_ref = (table.data, stats)
                    rows.append(row | stats)
                    del table
    bc.log(
        f"{bg:20s} DR {dr:8.0e} N {size:5d}: {len(rows)} rows, "
        f"{time.perf_counter() - started:.1f} s"
    )


def run(grid: Grid, backend_names: list[str]) -> dict[str, Any]:
    failures: dict[str, str] = {}
    backends = open_backends(backend_names, failures)
    load_before = bc.load_average()
    started = time.perf_counter()
    rows: list[dict[str, Any]] = []
    cache: dict[tuple[str, int], np.ndarray] = {}
    for bg, dr, size in grid.cases():
        run_case(grid, backends, bg, dr, size, rows, failures, cache)
    info = bc.machine_info(backends.get("gl-scan") or backends.get("gl-rd"), backends.get("cl"))
    info["load_average_before"] = load_before
    info["load_average_after"] = bc.load_average()
    info["wall_s"] = round(time.perf_counter() - started, 1)
    info["backends"] = {k: b.device() for k, b in backends.items()}
    for bk in backends.values():
        bk.close()
    config = {
        "dr_size": grid.dr_size,
        "dr_backgrounds": list(grid.dr_backgrounds),
        "drs": list(grid.drs),
        "sizes": list(grid.sizes),
        "size_backgrounds": list(grid.size_backgrounds),
        "size_drs": list(grid.size_drs),
        "orders": list(grid.orders),
        "widths": {n: grid.widths(n) for n in sorted({grid.dr_size, *grid.sizes})},
        "max_size": grid.max_size,
        "backend_encodings": {k: list(v) for k, v in BACKEND_ENCODINGS.items()},
        "sun_degrees": SUN_DEGREES,
        "sun_st": SUN_ST,
        "lines": LINES,
        "full_face_max": FULL_FACE_MAX,
        "seed": SEED,
        "floor": 1e-3,
    }
    report = {"machine": info, "config": config, "unavailable": failures, "results": rows}
    report["summary"] = summarise(rows)
    return report


# --------------------------------------------------------------------------------------------
# Targets and tables.


def _key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["background"], r["dr"], r["size"], r["order"], r["width"])


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The three targets of the accuracy issue, evaluated on every matched case."""
    wrap = {(*_key(r), r["backend"]): r for r in rows if r["encoding"] == "wrap"}
    wrap_cpu = {_key(r): r for r in rows if r["encoding"] == "wrap" and r["backend"] == "cpu-fast"}
    ratios: dict[int, list[tuple[float, dict[str, Any], dict[str, Any]]]] = {1: [], 2: [], 3: []}
    for p in rows:
        if p["encoding"] != "paper":
            continue
        w = wrap.get((*_key(p), p["backend"])) or wrap_cpu.get(_key(p))
        if w is None:
            continue
        ratios[p["order"]].append((p["max"] / max(w["max"], 1e-300), p, w))
    out: dict[str, Any] = {}
    for order in (2, 3):
        if not ratios[order]:
            continue
        worst = min(ratios[order], key=lambda x: x[0])
        out[f"ratio_order{order}"] = {
            "min_ratio": worst[0],
            "cases": len(ratios[order]),
            "worst_case": _where(worst[1])
            | {"paper_max": worst[1]["max"], "wrap_max": worst[2]["max"]},
            "target_met": worst[0] >= TARGET_RATIO,
        }
    if ratios[1]:
        worse = [x for x in ratios[1] if x[2]["max"] > max(x[1]["max"], 1e-13)]
        worst = min(ratios[1], key=lambda x: x[0])
        out["order1_never_worse"] = {
            "cases": len(ratios[1]),
            "worse_cases": len(worse),
            "min_ratio": worst[0],
            "worst_case": _where(worst[1])
            | {"paper_max": worst[1]["max"], "wrap_max": worst[2]["max"]},
            "target_met": not worse,
        }
    for label in ("wrap", "wrap-n8"):
        sel = [
            r for r in rows if r["encoding"] == label and r["order"] in (1, 2) and r["width"] >= 5
        ]
        if not sel:
            continue
        worst_row = max(sel, key=lambda r: r["max"])
        failing = [r for r in sel if r["max"] > TARGET_MAX]
        out[f"max_1e-5_{label}"] = {
            "cases": len(sel),
            "failing": len(failing),
            "worst": worst_row["max"],
            "worst_case": _where(worst_row),
            "failing_cases": [_where(r) | {"max": r["max"]} for r in failing[:40]],
            "target_met": not failing,
        }
    bound = [r for r in rows if "within_bound" in r]
    out["wrap_within_step_bound"] = {
        "cases": len(bound),
        "violations": sum(not r["within_bound"] for r in bound),
    }
    ident = [r for r in rows if "identical_to_cpu_fast" in r]
    out["wrap_bit_identical_across_backends"] = {
        "cases": len(ident),
        "identical": sum(r["identical_to_cpu_fast"] for r in ident),
    }
    return out


def _where(r: dict[str, Any]) -> dict[str, Any]:
    return {k: r[k] for k in ("background", "dr", "size", "order", "width", "backend")}


def _worst(rows: list[dict[str, Any]], stat: str = "max") -> float | None:
    vals = [r[stat] for r in rows]
    return max(vals) if vals else None


def markdown(report: dict[str, Any]) -> str:
    m, cfg, rows, s = report["machine"], report["config"], report["results"], report["summary"]
    lines = [
        "# Numerical stability of the SAT encodings",
        "",
        f"Generated by `bench/stability.py` ({'quick' if report.get('quick') else 'full'} grid). "
        f"Machine: {bc.machine_line(m)}. Load average (1, 5, 15 min) before / after: "
        f"{m['load_average_before']} / {m['load_average_after']} (other jobs share this "
        f"machine); {m['wall_s']} s in all.",
        "",
        "Error: `|F - F_ref| / F_ref` of the centred order-n filter of integer width w, decoded "
        "in float64 from the stored table, against the float64 direct convolution of the same "
        "float32 face. Faces: one dual-paraboloid face, luminance, median 1, floored at 1e-3, "
        f"plus a hard-edged sun of radiance DR and {cfg['sun_degrees']} degrees radius. "
        f"Evaluated at every texel of {cfg['lines']} face rows and {cfg['lines']} face columns "
        f"(through the sun, its edges, the borders, seeded random ones; every texel for "
        f"N <= {cfg['full_face_max']}): a lower bound of the true maximum over the face. "
        "Each table is planned and padded for the width it is read at, except `wrap-n8` "
        "(one table per order for all widths <= N/8, as the pipeline's SAT outputs).",
        "",
        f"Grid: dynamic-range sweep at N = {cfg['dr_size']} over {', '.join(cfg['dr_backgrounds'])}"
        f" and DR {', '.join(f'{d:g}' for d in cfg['drs'])}; size sweep N = "
        f"{', '.join(map(str, cfg['sizes']))} over {', '.join(cfg['size_backgrounds'])} at DR "
        f"{', '.join(f'{d:g}' for d in cfg['size_drs'])}; orders {cfg['orders']}; widths per N: "
        + "; ".join(f"{n}: {w}" for n, w in cfg["widths"].items())
        + ". Largest N per backend: "
        + ", ".join(f"{k} {v}" for k, v in cfg["max_size"].items())
        + ". Encodings per backend: "
        + "; ".join(f"{k}: {', '.join(v)}" for k, v in cfg["backend_encodings"].items())
        + ".",
        "",
        "## Targets",
        "",
    ]
    lines += target_lines(s)
    lines += ["", "## Max relative error against face size", ""]
    lines += size_table(rows, cfg)
    lines += ["", f"## Max relative error against dynamic range (N = {cfg['dr_size']})", ""]
    lines += dr_table(rows, cfg)
    lines += ["", "## Per backend (worst over every case it ran, widths >= 5)", ""]
    lines += backend_table(rows)
    if report["unavailable"]:
        lines += ["", "## Not measured", ""]
        lines += [f"- {k}: {v}" for k, v in report["unavailable"].items()]
    return "\n".join(lines) + "\n"


def _met(ok: bool) -> str:
    return "**met**" if ok else "**NOT met**"


def _case(c: dict[str, Any]) -> str:
    return (
        f"{c['background']}, DR {c['dr']:g}, N {c['size']}, order {c['order']}, "
        f"w {c['width']}, {c['backend']}"
    )


def target_lines(s: dict[str, Any]) -> list[str]:
    out = []
    for order in (2, 3):
        e = s.get(f"ratio_order{order}")
        if e:
            c = e["worst_case"]
            out.append(
                f"- wrap >= {TARGET_RATIO:g}x more accurate than paper (max relative error), "
                f"order {order}: smallest ratio {e['min_ratio']:.3g} over {e['cases']} cases "
                f"(paper {bc.fmt(c['paper_max'])} vs wrap {bc.fmt(c['wrap_max'])} at "
                f"{_case(c)}): {_met(e['target_met'])}"
            )
    e = s.get("order1_never_worse")
    if e:
        c = e["worst_case"]
        out.append(
            f"- wrap never worse than paper at order 1: worse in {e['worse_cases']} of "
            f"{e['cases']} cases; smallest ratio paper / wrap {e['min_ratio']:.3g} (paper "
            f"{bc.fmt(c['paper_max'])} vs wrap {bc.fmt(c['wrap_max'])} at {_case(c)}): "
            f"{_met(e['target_met'])}"
        )
    for label in ("wrap", "wrap-n8"):
        e = s.get(f"max_1e-5_{label}")
        if not e:
            continue
        what = "" if label == "wrap" else " (information: the pipeline's one table per order)"
        text = (
            f"- {label} max relative error <= {TARGET_MAX:g}, orders 1-2, widths >= 5{what}: "
            f"worst {bc.fmt(e['worst'])} at {_case(e['worst_case'])}; {e['failing']} of "
            f"{e['cases']} cases above: {_met(e['target_met'])}"
        )
        out.append(text)
        for c in e["failing_cases"][:12]:
            out.append(f"  - {bc.fmt(c['max'])} at {_case(c)}")
    b = s["wrap_within_step_bound"]
    out.append(
        f"- wrap within its a-priori bound step/2: {b['cases'] - b['violations']} of "
        f"{b['cases']} cases"
    )
    b = s["wrap_bit_identical_across_backends"]
    if b["cases"]:
        out.append(
            f"- wrap tables bit-identical to cpu-fast's on gl-scan / cl: {b['identical']} "
            f"of {b['cases']}"
        )
    return out


def _grid_rows(rows: list[dict[str, Any]], **eq: Any) -> list[dict[str, Any]]:
    return [r for r in rows if all(r[k] == v for k, v in eq.items())]


def size_table(rows: list[dict[str, Any]], cfg: dict[str, Any]) -> list[str]:
    sizes = cfg["sizes"]
    sel = [
        r
        for r in rows
        if r["background"] in cfg["size_backgrounds"]
        and r["dr"] in cfg["size_drs"]
        and r["width"] >= 5
    ]
    out = [
        "Worst max (and, after the slash, the worst median) over the size sweep's backgrounds "
        "and dynamic ranges, widths >= 5 and every backend that ran the encoding.",
        "",
        "| order | encoding | " + " | ".join(f"N={n}" for n in sizes) + " |",
        "|---|---|" + "---|" * len(sizes),
    ]
    for order in cfg["orders"]:
        for label in ENCODING_LABELS:
            cells = []
            for n in sizes:
                sub = _grid_rows(sel, order=order, encoding=label, size=n)
                cells.append(
                    f"{bc.fmt(_worst(sub))} / {bc.fmt(_worst(sub, 'median'))}" if sub else "-"
                )
            if any(c != "-" for c in cells):
                out.append(f"| {order} | {label} | " + " | ".join(cells) + " |")
    out += [
        "",
        "Smallest kernel only (w = 5), worst max:",
        "",
        "| order | encoding | " + " | ".join(f"N={n}" for n in sizes) + " |",
        "|---|---|" + "---|" * len(sizes),
    ]
    for order in cfg["orders"]:
        for label in ENCODING_LABELS:
            cells = [
                bc.fmt(_worst(_grid_rows(sel, order=order, encoding=label, size=n, width=5)))
                for n in sizes
            ]
            if any(c != "-" for c in cells):
                out.append(f"| {order} | {label} | " + " | ".join(cells) + " |")
    return out


def dr_table(rows: list[dict[str, Any]], cfg: dict[str, Any]) -> list[str]:
    drs = cfg["drs"]
    sel = [
        r
        for r in rows
        if r["size"] == cfg["dr_size"]
        and r["background"] in cfg["dr_backgrounds"]
        and r["width"] >= 5
    ]
    out = [
        "Worst max over the backgrounds, widths >= 5 and backends; per background in the JSON. "
        "Effective dynamic range (max / median of the face) per background: "
        + "; ".join(
            f"{b}: "
            + ", ".join(
                bc.fmt(_worst(_grid_rows(sel, background=b, dr=d), "dr_effective")) for d in drs
            )
            for b in cfg["dr_backgrounds"]
        )
        + ".",
        "",
        "| order | encoding | backend | " + " | ".join(f"DR {d:g}" for d in drs) + " |",
        "|---|---|---|" + "---|" * len(drs),
    ]
    for order in cfg["orders"]:
        for label in ENCODING_LABELS:
            for backend in BACKENDS:
                sub = _grid_rows(sel, order=order, encoding=label, backend=backend)
                if not sub:
                    continue
                cells = [bc.fmt(_worst(_grid_rows(sub, dr=d))) for d in drs]
                out.append(f"| {order} | {label} | {backend} | " + " | ".join(cells) + " |")
    return out


def backend_table(rows: list[dict[str, Any]]) -> list[str]:
    out = [
        "| backend | encoding | largest N | order 1 | order 2 | order 3 | build ms (median) |",
        "|---|---|---|---|---|---|---|",
    ]
    for backend in BACKENDS:
        for label in ENCODING_LABELS:
            sub = [
                r
                for r in rows
                if r["backend"] == backend and r["encoding"] == label and r["width"] >= 5
            ]
            if not sub:
                continue
            cells = [bc.fmt(_worst(_grid_rows(sub, order=o))) for o in (1, 2, 3)]
            build = float(np.median([r["build_ms"] for r in sub]))
            out.append(
                f"| {backend} | {label} | {max(r['size'] for r in sub)} | "
                + " | ".join(cells)
                + f" | {build:.1f} |"
            )
    return out


# --------------------------------------------------------------------------------------------
# Plots.

COLOURS = {
    "float32": "tab:red",
    "paper": "tab:orange",
    "float64": "tab:purple",
    "wrap": "tab:green",
    "wrap-n8": "tab:olive",
}
MARKERS = {"cpu-fast": "o", "cpu-reference": "D", "gl-scan": "s", "gl-rd": "^", "cl": "v"}


def plots(report: dict[str, Any], out: Path) -> list[Path]:
    plt = bc.pyplot()
    rows, cfg = report["results"], report["config"]
    written = []
    orders = cfg["orders"]

    def axes(title: str) -> tuple[Any, Any]:
        fig, ax = plt.subplots(1, len(orders), figsize=(5 * len(orders), 4.2), squeeze=False)
        fig.suptitle(title, fontsize=10)
        return fig, ax[0]

    def finish(
        fig: Any,
        ax: Any,
        xlabel: str,
        name: str,
        ylabel: str = "max relative error (solid), median (dotted)",
    ) -> None:
        for a, order in zip(ax, orders, strict=True):
            a.axhline(TARGET_MAX, color="k", lw=0.8, ls=":")
            a.set_xscale("log", base=10 if "dynamic" in xlabel else 2)
            a.set_yscale("log")
            a.set_xlabel(xlabel)
            a.set_title(f"order {order}")
            a.grid(True, which="major", alpha=0.3)
        ax[0].set_ylabel(ylabel)
        ax[-1].legend(fontsize=7, loc="best")
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    # Error vs dynamic range, per encoding (worst over backgrounds, backends, widths >= 5).
    sel = [
        r
        for r in rows
        if r["size"] == cfg["dr_size"]
        and r["width"] >= 5
        and r["background"] in cfg["dr_backgrounds"]
    ]
    fig, ax = axes(
        f"Error vs dynamic range, N = {cfg['dr_size']} (worst over backgrounds "
        "and backends, widths >= 5; dotted line: 1e-5)"
    )
    for a, order in zip(ax, orders, strict=True):
        for label in ENCODING_LABELS:
            pts = [(d, _grid_rows(sel, order=order, encoding=label, dr=d)) for d in cfg["drs"]]
            pts = [(d, sub) for d, sub in pts if sub]
            if not pts:
                continue
            x = [d for d, _ in pts]
            a.plot(
                x, [_worst(sub) for _, sub in pts], "-o", color=COLOURS[label], label=label, ms=3
            )
            a.plot(x, [_worst(sub, "median") for _, sub in pts], ":", color=COLOURS[label])
    finish(fig, ax, "nominal dynamic range (sun radiance / median)", "stability_dr.png")

    # Error vs size, per encoding (worst over the size sweep's cases, widths >= 5).
    sel = [
        r
        for r in rows
        if r["background"] in cfg["size_backgrounds"]
        and r["dr"] in cfg["size_drs"]
        and r["width"] >= 5
    ]
    fig, ax = axes(
        "Error vs face size (worst over "
        f"{', '.join(cfg['size_backgrounds'])}, DR "
        f"{', '.join(f'{d:g}' for d in cfg['size_drs'])}, backends, widths >= 5)"
    )
    for a, order in zip(ax, orders, strict=True):
        for label in ENCODING_LABELS:
            pts = [(n, _grid_rows(sel, order=order, encoding=label, size=n)) for n in cfg["sizes"]]
            pts = [(n, sub) for n, sub in pts if sub]
            if not pts:
                continue
            x = [n for n, _ in pts]
            a.plot(
                x, [_worst(sub) for _, sub in pts], "-o", color=COLOURS[label], label=label, ms=3
            )
            a.plot(x, [_worst(sub, "median") for _, sub in pts], ":", color=COLOURS[label])
    finish(fig, ax, "face size N (texels)", "stability_size.png")

    # Per backend: each (encoding, backend) against size.
    fig, ax = axes("Per backend: max relative error vs face size (same cases)")
    for a, order in zip(ax, orders, strict=True):
        for label in ENCODING_LABELS:
            for backend in BACKENDS:
                pts = [
                    (n, _grid_rows(sel, order=order, encoding=label, size=n, backend=backend))
                    for n in cfg["sizes"]
                ]
                pts = [(n, sub) for n, sub in pts if sub]
                if not pts:
                    continue
                a.plot(
                    [n for n, _ in pts],
                    [_worst(sub) for _, sub in pts],
                    "-",
                    marker=MARKERS[backend],
                    color=COLOURS[label],
                    ms=4,
                    lw=0.8,
                    label=f"{label} {backend}",
                )
    finish(fig, ax, "face size N (texels)", "stability_backends.png", "max relative error")
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small CPU-only subset (CI)")
    parser.add_argument(
        "--backends",
        default=None,
        help=f"comma-separated subset of {','.join(BACKENDS)} (quick: cpu only)",
    )
    parser.add_argument("--out", default=str(bc.RESULTS))
    parser.add_argument(
        "--render", default=None, help="rewrite md and plots from this JSON (no measuring)"
    )
    args = parser.parse_args(argv)
    if args.render:
        report = json.loads(Path(args.render).read_text())
        report["summary"] = summarise(report["results"])
    else:
        grid = QUICK if args.quick else FULL
        names = args.backends or ("cpu-fast,cpu-reference" if args.quick else ",".join(BACKENDS))
        report = run(grid, names.split(","))
        report["quick"] = args.quick
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    text = markdown(report)
    bc.write_json(out / "stability.json", report)
    (out / "stability.md").write_text(text)
    written = plots(report, out)
    print(text)
    bc.log(f"wrote {out}/stability.{{md,json}} and {', '.join(p.name for p in written)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
