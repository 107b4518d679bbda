"""First bake against second bake on a fresh install (issue #13: at most 2x).

What a new user, a fresh container or a farm node meets: a fresh virtual environment with
satbake's locked runtime packages (``requirements/user.txt``) and satbake's wheel, empty caches
(``XDG_CACHE_HOME`` points to a new folder), the installed package made read-only, then
``satbake bake`` of the example probe at default settings, twice, each time in a new process
and into a new output folder (so the content cache cannot answer the second).  Printed and
written to ``bench/results/first_run.{md,json}``: each bake's wall time, the ratio first / second,
``import satbake`` in a fresh process, and whether anything was written inside the install.

    .venv/bin/python bench/first_run.py                 # builds the wheel from this checkout
    .venv/bin/python bench/first_run.py --wheel dist/satbake-0.1.0-cp311-....whl --repeat 3

``--repeat N`` makes N fresh installs (each pays its own first bake) and reports the median.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, ROOT, log, machine_info, write_json

PROBE = ROOT / "examples" / "probes" / "courtyard.exr"
TARGET = 2.0


def build_wheel(into: Path) -> Path:
    """The wheel of this checkout, built with the locked build tools of ``.venv``."""
    log("building the wheel")
    subprocess.run(
        [sys.executable, "-m", "build", "-q", "--wheel", "--no-isolation", "--outdir", str(into)],
        cwd=ROOT,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return next(into.glob("satbake-*.whl"))


def fresh_install(wheel: Path, where: Path) -> Path:
    """A new venv at ``where`` with the locked runtime packages and ``wheel``; its python."""
    subprocess.run([sys.executable, "-m", "venv", str(where)], check=True)
    python = where / "bin" / "python"
    pip = [str(python), "-m", "pip", "install", "-q", "--no-deps"]
    lock = ROOT / "requirements" / "user.txt"
    subprocess.run([*pip, "--require-hashes", "-r", str(lock)], check=True)
    subprocess.run([*pip, str(wheel)], check=True)
    return python


def site_packages(python: Path) -> Path:
    out = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['platlib'])"],
        check=True,
        capture_output=True,
        text=True,
    )
    return Path(out.stdout.strip())


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def timed(command: list[str], env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def one_install(wheel: Path, work: Path) -> dict[str, Any]:
    python = fresh_install(wheel, work / "venv")
    satbake = str(python.parent / "satbake")
    site = site_packages(python)
    package = site / "satbake"
    subprocess.run(["chmod", "-R", "a-w", str(package)], check=True)  # a read-only install
    before = listing(package)
    env = {**os.environ, "XDG_CACHE_HOME": str(work / "cache")}
    env.pop("SATBAKE_LUT_CACHE", None)
    bake = [satbake, "bake", str(PROBE), "-q"]
    first = timed([*bake, "-o", str(work / "out-first")], env)
    second = timed([*bake, "-o", str(work / "out-second")], env)
    third = timed([*bake, "-o", str(work / "out-third")], env)
    import_time = timed([str(python), "-c", "import satbake"], env)
    written = sorted(listing(package) - before)
    subprocess.run(["chmod", "-R", "u+w", str(package)], check=True)
    manifest = json.loads((work / "out-first" / PROBE.stem / "manifest.json").read_text())
    return {
        "first_s": round(first, 3),
        "second_s": round(second, 3),
        "third_s": round(third, 3),
        "ratio": round(first / second, 3),
        "import_s": round(import_time, 3),
        "written_in_install": written,
        "first_timings": manifest.get("timings"),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", type=Path, help="the wheel to install (default: build one)")
    parser.add_argument("--repeat", type=int, default=1, help="fresh installs to measure")
    parser.add_argument("--no-write", action="store_true", help="do not write bench/results")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="satbake-first-run-") as tmp:
        wheel = args.wheel or build_wheel(Path(tmp) / "dist")
        runs = []
        for k in range(args.repeat):
            log(f"fresh install {k + 1} of {args.repeat}")
            runs.append(one_install(wheel, Path(tmp) / f"run{k}"))
            log(json.dumps({key: v for key, v in runs[-1].items() if key != "first_timings"}))
    ratio = statistics.median(r["ratio"] for r in runs)
    result = {
        "machine": machine_info(),
        "probe": str(PROBE.relative_to(ROOT)),
        "wheel": wheel.name,
        "target_ratio": TARGET,
        "median_ratio": ratio,
        "met": ratio <= TARGET and not any(r["written_in_install"] for r in runs),
        "runs": runs,
        "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    lines = [
        "# First bake against second bake, fresh install",
        "",
        f"Measured {result['measured']} by `bench/first_run.py` on {result['machine']['cpu_model']}"
        f", {result['machine']['cores']} cores (load {result['machine']['load_average']}); "
        f"probe `{result['probe']}` at default settings, wheel `{wheel.name}` installed "
        "read-only into a fresh venv from `requirements/user.txt`, empty caches.",
        "",
        "| install | first bake (s) | second (s) | third (s) | first / second | import (s) |"
        " written in the install |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, r in enumerate(runs, 1):
        lines.append(
            f"| {k} | {r['first_s']:.2f} | {r['second_s']:.2f} | {r['third_s']:.2f} | "
            f"{r['ratio']:.2f} | {r['import_s']:.2f} | {len(r['written_in_install'])} files |"
        )
    verdict = "met" if result["met"] else "NOT met"
    lines += ["", f"Median first / second: **{ratio:.2f}** (target <= {TARGET}): {verdict}."]
    print("\n".join(lines))
    if not args.no_write:
        write_json(RESULTS / "first_run.json", result)
        (RESULTS / "first_run.md").write_text("\n".join(lines) + "\n")
    return 0 if result["met"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
