"""Content cache: an unchanged probe is never baked twice, SATs are reused, concurrency is safe.

Guards against: an asset pipeline re-baking every probe on every run (minutes of GPU time), a
stale result served after the input or a setting changed, and two processes racing on one output
folder (a torn or mixed result).  Work is counted by wrapping the backend's ``build`` and the
pipeline's probe ``load``; timings are measured here and printed.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from satbake_cli import main

from satbake.errors import ExitCode
from satbake.manifest import read_manifest
from satbake.pipeline.cache import Cache, result_class
from satbake.pipeline.flow import bake
from satbake.sat import backends
from satbake.sat.backends.cpu import CPUBackend
from satbake.settings import Settings
from tests.helpers import faults
from tests.helpers.hardening import start_satbake
from tests.helpers.paths import EXAMPLE_PROBE

SETTINGS = Settings(face_size=16, backend="cpu", orders=(1, 2), outputs=("faces", "sat"))


class OtherCPU(CPUBackend):
    """A second backend with its own result class for float tables."""

    name = "cpu2"

    def device(self, *args: object) -> str:
        return "another device"


@pytest.fixture
def work(monkeypatch):
    """Counts of probe loads and table builds in this process."""
    from satbake.pipeline import flow as pipeline

    counts = {"load": 0, "build": 0}
    real_load, real_many = pipeline.load, CPUBackend.build_many

    def load(*args, **kwargs):
        counts["load"] += 1
        return real_load(*args, **kwargs)

    def build_many(self, image, plans):  # every CPU build goes here (build = build_many([p]))
        counts["build"] += len(plans)
        return real_many(self, image, plans)

    monkeypatch.setattr(pipeline, "load", load)
    monkeypatch.setattr(CPUBackend, "build_many", build_many)
    monkeypatch.setitem(backends.REGISTRY, "cpu2", "tests.pipeline.test_cache:OtherCPU")
    return counts


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - start


def test_unchanged_probe_is_not_baked_again(tmp_path, work):
    cache = tmp_path / "cache"
    first, t_first = _timed(bake, EXAMPLE_PROBE, tmp_path / "o", settings=SETTINGS, cache=cache)
    assert first["cache"]["outcome"] == "baked" and work == {"load": 1, "build": 4}
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "o").iterdir()}
    again, t_again = _timed(bake, EXAMPLE_PROBE, tmp_path / "o", settings=SETTINGS, cache=cache)
    assert again["cache"]["outcome"] == "unchanged"
    assert work == {"load": 1, "build": 4}, "a no-op re-bake loaded or built something"
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "o").iterdir()} == before
    assert t_again < 0.25, f"no-op re-bake took {t_again:.3f} s"
    print(
        f"\nfirst bake {t_first * 1e3:.1f} ms; no-op re-bake {t_again * 1e3:.2f} ms "
        f"(0 loads, 0 table builds)"
    )


def test_same_content_elsewhere_is_linked_from_the_cache(tmp_path, work):
    cache = tmp_path / "cache"
    bake(EXAMPLE_PROBE, tmp_path / "a", settings=SETTINGS, cache=cache)
    copy = tmp_path / "renamed.exr"
    copy.write_bytes(EXAMPLE_PROBE.read_bytes())
    manifest, elapsed = _timed(bake, copy, tmp_path / "b", settings=SETTINGS, cache=cache)
    assert manifest["cache"]["outcome"] == "reused" and work["load"] == 1
    assert manifest["input"]["path"] == str(copy)
    assert read_manifest(tmp_path / "b")["input"]["path"] == str(copy)
    a, b = tmp_path / "a" / "sat_order2.exr", tmp_path / "b" / "sat_order2.exr"
    assert a.read_bytes() == b.read_bytes()
    print(f"\nreuse into a new folder: {elapsed * 1e3:.2f} ms, 0 loads, 0 builds")


def test_a_changed_output_setting_reuses_the_cached_sats(tmp_path, work):
    """Only the result key changes: the tables come from the SAT cache, no backend build."""
    cache = tmp_path / "cache"
    bake(EXAMPLE_PROBE, tmp_path / "o", settings=SETTINGS, cache=cache)
    assert work["build"] == 4
    changed = SETTINGS.replace(exr_compression="none", outputs=("sat",))
    manifest, elapsed = _timed(bake, EXAMPLE_PROBE, tmp_path / "o", settings=changed, cache=cache)
    assert manifest["cache"]["outcome"] == "baked" and manifest["backend"]["cached"] is True
    assert work == {"load": 2, "build": 4}, "cached SATs were rebuilt"
    print(f"\nnew output settings: {elapsed * 1e3:.1f} ms, 4 of 4 tables from the cache")


def test_adding_a_roughness_level_reuses_the_cached_sats(tmp_path, work):
    """The chain's per-level tables come from the cache; only the new level's are built (both are
    sat levels: GGX r <= 0.35)."""
    cache = tmp_path / "cache"
    base = SETTINGS.replace(
        outputs=("chain",), roughness=(0.0, 0.3), chain_layouts=("dual-paraboloid",)
    )
    first, t_first = _timed(bake, EXAMPLE_PROBE, tmp_path / "o", settings=base, cache=cache)
    built = work["build"]
    assert built == first["cache"]["tables_built"] > 0
    more = base.replace(roughness=(0.0, 0.25, 0.3))
    manifest, elapsed = _timed(bake, EXAMPLE_PROBE, tmp_path / "o", settings=more, cache=cache)
    new_level = work["build"] - built
    assert manifest["cache"]["outcome"] == "baked"
    assert manifest["cache"]["tables_reused"] == built, "the old level's tables were rebuilt"
    assert new_level == manifest["cache"]["tables_built"] and 0 < new_level <= built
    levels = [e["roughness"] for e in manifest["prefilter"]["chain"]]
    assert levels == [0.0, 0.25, 0.3]
    print(
        f"\nchain (0, 0.3): {t_first:.2f} s, {built} tables built; adding level 0.25: "
        f"{elapsed:.2f} s, {built} tables reused, {new_level} built"
    )


def test_force_rebuilds_and_changed_bytes_bake_again(tmp_path, work):
    cache = tmp_path / "cache"
    bake(EXAMPLE_PROBE, tmp_path / "o", settings=SETTINGS, cache=cache)
    forced = bake(EXAMPLE_PROBE, tmp_path / "o", settings=SETTINGS, cache=cache, force=True)
    assert forced["cache"]["outcome"] == "baked" and work == {"load": 2, "build": 8}
    probe = tmp_path / "p.exr"
    _write_probe(probe, 1.0)
    bake(probe, tmp_path / "p", settings=SETTINGS, cache=cache)
    _write_probe(probe, 2.0)  # same name, new content
    manifest = bake(probe, tmp_path / "p", settings=SETTINGS, cache=cache)
    assert manifest["cache"]["outcome"] == "baked" and work["build"] == 16


def test_result_class_keys_float_tables_by_backend(tmp_path, work):
    """wrap tables are one class on every backend; paper tables are not shared across backends."""
    assert result_class(SETTINGS) == result_class(SETTINGS.replace(backend="cpu2")) == "exact"
    assert result_class(SETTINGS.replace(outputs=("faces",))) == "none"
    paper = SETTINGS.replace(encoding="paper")
    assert result_class(paper).startswith("cpu:")
    assert result_class(paper.replace(backend="cpu2")) == "cpu2:another device"
    cache = tmp_path / "cache"
    bake(EXAMPLE_PROBE, tmp_path / "w", settings=SETTINGS.replace(backend="cpu2"), cache=cache)
    reused = bake(EXAMPLE_PROBE, tmp_path / "w2", settings=SETTINGS, cache=cache)
    assert reused["cache"]["outcome"] == "reused"
    bake(EXAMPLE_PROBE, tmp_path / "p", settings=paper.replace(backend="cpu2"), cache=cache)
    other = bake(EXAMPLE_PROBE, tmp_path / "p2", settings=paper, cache=cache)
    assert other["cache"]["outcome"] == "baked" and other["backend"]["name"] == "cpu"


def test_damaged_sat_entry_is_rebuilt_and_a_failing_store_never_fails_the_bake(tmp_path, work):
    cache = tmp_path / "cache"
    bake(EXAMPLE_PROBE, tmp_path / "o", settings=SETTINGS, cache=cache)
    for entry in (cache / "sats").rglob("*.npz"):
        entry.write_bytes(b"damaged")
    changed = SETTINGS.replace(exr_compression="none")
    assert bake(EXAMPLE_PROBE, tmp_path / "o", settings=changed, cache=cache)
    assert work["build"] == 8  # every damaged table rebuilt
    blocked = tmp_path / "blocked"
    blocked.mkdir()
    (blocked / "results").write_text("a file where the results folder should be")
    manifest = bake(EXAMPLE_PROBE, tmp_path / "x", settings=SETTINGS, cache=blocked)
    assert manifest["cache"]["outcome"] == "baked" and (tmp_path / "x" / "manifest.json").exists()


def test_cli_cache_flags(tmp_path, capsys):
    args = ["bake", str(EXAMPLE_PROBE), "--face-size", "16", "--backend", "cpu", "--json"]
    assert main([*args, "-o", str(tmp_path / "a"), "--no-cache"]) == ExitCode.OK
    assert not (tmp_path / "a" / ".satbake-cache").exists()
    assert main([*args, "-o", str(tmp_path / "b")]) == ExitCode.OK
    assert (tmp_path / "b" / ".satbake-cache" / "results").is_dir()
    capsys.readouterr()
    assert main([*args, "-o", str(tmp_path / "b")]) == ExitCode.OK
    summary = json.loads(capsys.readouterr().out)
    assert summary["summary"]["unchanged"] == 1 and summary["results"][0]["outcome"] == "unchanged"
    assert main([*args, "-o", str(tmp_path / "b"), "--force"]) == ExitCode.OK
    assert json.loads(capsys.readouterr().out)["summary"]["baked"] == 1
    assert main([*args, "-o", str(tmp_path / "c"), "--cache-dir", str(tmp_path / "shared")]) == 0
    assert (tmp_path / "shared" / "results").is_dir()


def test_two_processes_baking_the_same_probe_make_one_correct_result(tmp_path):
    """Concurrent bakes serialise on the cache locks: one bakes, the other finds its result."""
    out = tmp_path / "out"
    args = [
        "bake",
        str(EXAMPLE_PROBE),
        "--face-size",
        "16",
        "--backend",
        "cpu",
        "--json",
        "--jobs",
        "1",
        "--cache-dir",
        str(tmp_path / "cache"),
    ]
    slow = faults.env(slow=0.6)  # the first bake holds its locks for 0.6 s
    start = time.perf_counter()
    procs = [
        start_satbake(*args, "-o", str(out), env=slow),
        start_satbake(*args, "-o", str(out), env=slow),
        start_satbake(*args, "-o", str(tmp_path / "other"), env=slow),
    ]
    outcomes = []
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 0, stderr
        outcomes.append(json.loads(stdout)["results"][0]["outcome"])
    elapsed = time.perf_counter() - start
    assert sorted(outcomes) in (["baked", "reused", "unchanged"], ["baked", "unchanged", "reused"])
    assert sorted(outcomes).count("baked") == 1, outcomes
    for folder in (out / "courtyard", tmp_path / "other" / "courtyard"):
        manifest = read_manifest(folder)
        assert {f["path"] for f in manifest["files"]} <= {p.name for p in folder.iterdir()}
    assert not [p for p in out.iterdir() if p.name.endswith((".partial", ".old"))]
    print(f"\n3 concurrent bakes of one probe: outcomes {outcomes}, {elapsed:.2f} s")


def _write_probe(path: Path, value: float) -> None:
    import OpenImageIO as oiio

    ramp = np.linspace(0.5, 1.5, 16 * 32 * 3, dtype=np.float32).reshape(16, 32, 3)
    image = value * ramp  # front and back faces differ (identical faces share one table)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(32, 16, 3, oiio.FLOAT))
    out.write_image(image)
    out.close()


def test_cache_repr_and_layout(tmp_path):
    cache = Cache(tmp_path / "c")
    assert "c" in repr(cache)
    bake(EXAMPLE_PROBE, tmp_path / "o", settings=SETTINGS, cache=cache)
    assert sorted(p.name for p in cache.root.iterdir()) == ["results", "sats"]
    assert len(list((cache.root / "sats").rglob("*.npz"))) == 4
