"""The accuracy benches run end to end in their ``--quick`` modes (CPU only, no peers)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.paths import ROOT


def _run(script: str, out: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / script), "--quick", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.mark.slow
def test_stability_quick_runs_and_meets_the_targets_on_its_subset(tmp_path):
    _run("stability.py", tmp_path)
    for name in ("stability.md", "stability.json", "stability_dr.png", "stability_size.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    report = json.loads((tmp_path / "stability.json").read_text())
    assert not report["unavailable"], report["unavailable"]
    s = report["summary"]
    assert s["ratio_order2"]["target_met"] and s["ratio_order3"]["target_met"], s
    assert s["order1_never_worse"]["target_met"], s["order1_never_worse"]
    assert s["max_1e-5_wrap"]["target_met"], s["max_1e-5_wrap"]
    assert s["wrap_within_step_bound"]["violations"] == 0
    encodings = {r["encoding"] for r in report["results"]}
    assert {"float32", "paper", "float64", "wrap", "wrap-n8"} <= encodings


@pytest.mark.slow
def test_time_vs_error_quick_runs_satbake_and_scores_it(tmp_path):
    _run("time_vs_error.py", tmp_path)
    for name in ("time_vs_error.md", "time_vs_error.json", "time_vs_error_pmndrs_warehouse.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    report = json.loads((tmp_path / "time_vs_error.json").read_text())
    assert not report["unavailable"], report["unavailable"]
    (row,) = report["results"]
    assert row["tool"] == "satbake" and row["seconds"] > 0
    assert row["batch_per_probe_s"] > 0
    # A wrong orientation or lobe gives O(1) errors; satbake's chain is within a few percent even
    # at cube 64 (whose last mips are 2 x 2 texels a face).
    assert math.isfinite(row["mean"]) and row["mean"] < 0.1, row["levels"]
    assert all(all(b["outputs_identical_to_cold"].values()) for b in report["batch"])
