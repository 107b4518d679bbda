"""Issue #14 [hardening] item 4: cache entries verified by content hash (satbake.pipeline.cache)."""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from satbake.manifest import read_manifest
from satbake.pipeline import engine_stage as engine_outputs
from satbake.pipeline.cache import CHECKSUMS_NAME, file_sha256
from satbake.pipeline.flow import bake
from satbake.settings import Settings
from tests.helpers.paths import EXAMPLE_PROBE

_CACHE4_SETTINGS = Settings(
    face_size=16,
    backend="cpu",
    orders=(1, 2),
    outputs=("faces", "sat", "brdf_lut"),
    brdf_lut_size=8,
    brdf_lut_samples=64,
)


@pytest.fixture
def cache4(tmp_path, monkeypatch):
    """A private LUT cache, and the files of a clean (uncached) bake to compare against."""
    monkeypatch.setenv("SATBAKE_LUT_CACHE", str(tmp_path / "lut"))
    clean = tmp_path / "clean"
    bake(EXAMPLE_PROBE, clean, settings=_CACHE4_SETTINGS)
    return _cache4_files(clean)


_CACHE4_CAPDATE = re.compile(rb"(capDate\x00string\x00\x13\x00\x00\x00).{19}", re.S)


def _cache4_files(folder: Path) -> dict[str, bytes]:
    """Every file the manifest lists, by path (the manifest itself holds timings: left out).

    brdf_lut.exr carries the EXR ``capDate`` attribute (the time it was written): masked.
    """
    manifest = read_manifest(folder)
    return {
        f["path"]: _CACHE4_CAPDATE.sub(rb"\1" + b"0" * 19, (folder / f["path"]).read_bytes())
        for f in manifest["files"]
    }


def _cache4_entry(cache: Path) -> Path:
    (entry,) = (cache / "results").iterdir()
    return entry


def _cache4_damage(path: Path, how: str) -> None:
    """Damage a file in place (hard links share it): truncate, garble or delete it."""
    if how == "delete":
        path.unlink()
        return
    with path.open("r+b") as handle:
        size = handle.seek(0, 2)
        if how == "truncate":
            handle.truncate(size // 2)
        else:  # garble: same size, some bytes flipped mid-file
            handle.seek(size // 2)
            chunk = handle.read(16)
            handle.seek(size // 2)
            handle.write(bytes(b ^ 0xFF for b in chunk))


def _cache4_warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def _cache4_bake_logged(caplog, out: Path, cache: Path) -> tuple[dict, list[str]]:
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="satbake"):
        manifest = bake(EXAMPLE_PROBE, out, settings=_CACHE4_SETTINGS, cache=cache)
    return manifest, _cache4_warnings(caplog)


@pytest.mark.parametrize("how", ["truncate", "garble"])
@pytest.mark.parametrize("name", ["sat_order2.exr", "faces.exr", "brdf_lut.png"])
def test_cache4_damaged_cache_file_is_not_reported_unchanged(tmp_path, cache4, caplog, how, name):
    """#14.4: a cache file damaged in place (so its hard-linked output too) is rebaked."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    assert bake(EXAMPLE_PROBE, out, settings=_CACHE4_SETTINGS, cache=cache)
    _cache4_damage(_cache4_entry(cache) / name, how)
    assert (out / name).read_bytes() != cache4[name]  # the published file is damaged too
    manifest, warnings = _cache4_bake_logged(caplog, out, cache)
    assert manifest["cache"]["outcome"] == "baked"
    assert len(warnings) == 1 and "\n" not in warnings[0], warnings
    assert str(EXAMPLE_PROBE) in warnings[0] and str(out / name) in warnings[0]
    assert _cache4_files(out) == cache4
    again, warnings = _cache4_bake_logged(caplog, out, cache)  # the entry is whole again
    assert again["cache"]["outcome"] == "unchanged" and not warnings
    shutil.rmtree(out)
    again, warnings = _cache4_bake_logged(caplog, out, cache)
    assert again["cache"]["outcome"] == "reused" and not warnings
    assert _cache4_files(out) == cache4


@pytest.mark.parametrize("how", ["truncate", "garble", "delete"])
@pytest.mark.parametrize("name", ["sat_order1.exr", "manifest.json", CHECKSUMS_NAME])
def test_cache4_damaged_entry_is_evicted_not_reused(tmp_path, cache4, caplog, how, name):
    """#14.4: output folder deleted, entry damaged: the re-bake evicts it and bakes again."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    bake(EXAMPLE_PROBE, out, settings=_CACHE4_SETTINGS, cache=cache)
    shutil.rmtree(out)
    damaged = _cache4_entry(cache) / name
    _cache4_damage(damaged, how)
    manifest, warnings = _cache4_bake_logged(caplog, out, cache)
    assert manifest["cache"]["outcome"] == "baked"
    assert len(warnings) == 1 and "\n" not in warnings[0], warnings
    assert str(EXAMPLE_PROBE) in warnings[0] and str(damaged) in warnings[0]
    assert _cache4_files(out) == cache4
    assert not [p for p in (cache / "results").iterdir() if p.name.startswith(".")]
    shutil.rmtree(out)  # the stored entry is a good one again
    again, warnings = _cache4_bake_logged(caplog, out, cache)
    assert again["cache"]["outcome"] == "reused" and not warnings
    assert _cache4_files(out) == cache4


def test_cache4_deleted_cache_file_leaves_a_whole_output_unchanged(tmp_path, cache4, caplog):
    """#14.4: a cache file deleted (its published link intact): the output still verifies."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    bake(EXAMPLE_PROBE, out, settings=_CACHE4_SETTINGS, cache=cache)
    (_cache4_entry(cache) / "sat_order2.exr").unlink()
    manifest, warnings = _cache4_bake_logged(caplog, out, cache)
    assert manifest["cache"]["outcome"] == "unchanged" and not warnings
    assert _cache4_files(out) == cache4


@pytest.mark.parametrize("how", ["truncate", "garble", "delete-checksums"])
def test_cache4_damaged_published_copy_is_rebuilt(tmp_path, cache4, caplog, how):
    """#14.4: a published output replaced by a damaged copy (own inode) is rebuilt."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    bake(EXAMPLE_PROBE, out, settings=_CACHE4_SETTINGS, cache=cache)
    published = out / "sat_order2.exr"
    if how == "delete-checksums":  # nothing can vouch for the output: rebuilt, silently
        (_cache4_entry(cache) / CHECKSUMS_NAME).unlink()
        _cache4_damage(published, "garble")
    else:
        copy = tmp_path / "copy"
        copy.write_bytes(published.read_bytes())
        _cache4_damage(copy, how)
        copy.replace(published)
    manifest, warnings = _cache4_bake_logged(caplog, out, cache)
    assert manifest["cache"]["outcome"] != "unchanged"
    assert _cache4_files(out) == cache4
    if how == "delete-checksums":
        assert manifest["cache"]["outcome"] == "baked"
        assert len(warnings) == 1 and CHECKSUMS_NAME in warnings[0], warnings
    else:  # the entry is intact: relinked from it
        assert manifest["cache"]["outcome"] == "reused"
        assert len(warnings) == 1 and "\n" not in warnings[0], warnings
        assert str(EXAMPLE_PROBE) in warnings[0] and str(published) in warnings[0]


def test_cache4_garbled_sat_entries_are_rebuilt(tmp_path, cache4, caplog):
    """#14.4: SAT entries carry a sha256 too: garbled ones are evicted and rebuilt."""
    cache = tmp_path / "cache"
    bake(EXAMPLE_PROBE, tmp_path / "out", settings=_CACHE4_SETTINGS, cache=cache)
    tables = sorted((cache / "sats").rglob("*.npz"))
    assert tables
    for table in tables:
        _cache4_damage(table, "garble")
    changed = _CACHE4_SETTINGS.replace(exr_compression="none")  # same tables, new result key
    bake(EXAMPLE_PROBE, tmp_path / "ref", settings=changed)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="satbake"):
        bake(EXAMPLE_PROBE, tmp_path / "new", settings=changed, cache=cache)
    warnings = _cache4_warnings(caplog)
    assert len(warnings) == len(tables) and all(
        any(str(t) in w for w in warnings) for t in tables
    ), warnings
    assert all(w.startswith(f"{EXAMPLE_PROBE}: ") for w in warnings), warnings
    assert _cache4_files(tmp_path / "new") == _cache4_files(tmp_path / "ref")


@pytest.mark.parametrize("damage", ["nan", "range", "float32", "shape", "bytes"])
def test_cache4_invalid_brdf_lut_cache_is_recomputed(tmp_path, monkeypatch, caplog, damage):
    """#14.4: the BRDF LUT cache is validated on load (shape, dtype, finite, [0, 1])."""
    monkeypatch.setenv("SATBAKE_LUT_CACHE", str(tmp_path / "lut"))
    good, cached = engine_outputs.cached_brdf_lut(8, 64, "gltf")
    assert not cached
    (path,) = (tmp_path / "lut").iterdir()
    bad = {
        "nan": np.full_like(good, np.nan),
        "range": good * 3.0,
        "float32": good.astype(np.float32),
        "shape": good[:4],
    }
    if damage == "bytes":
        path.write_bytes(b"\x93NUMPY garbage")
    else:
        np.save(path, bad[damage])
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="satbake"):
        lut, cached = engine_outputs.cached_brdf_lut(8, 64, "gltf")
    warnings = _cache4_warnings(caplog)
    assert not cached and np.array_equal(lut, good)
    assert len(warnings) == 1 and str(path) in warnings[0], warnings
    again, cached = engine_outputs.cached_brdf_lut(8, 64, "gltf")  # rewritten, valid
    assert cached and np.array_equal(again, good)


def test_cache4_nan_lut_cache_never_reaches_a_bake(tmp_path, cache4, caplog):
    """#14.4: a NaN-filled LUT cache: the baked brdf_lut files equal a clean bake's."""
    (path,) = (tmp_path / "lut").iterdir()
    np.save(path, np.full((8, 8, 2), np.nan))
    manifest, warnings = _cache4_bake_logged(caplog, tmp_path / "out", tmp_path / "cache")
    assert manifest["cache"]["outcome"] == "baked"
    assert len(warnings) == 1 and str(path) in warnings[0], warnings
    assert _cache4_files(tmp_path / "out") == cache4


def test_cache4_cli_rebakes_a_truncated_cache_file_with_one_warning(tmp_path, cache4):
    """#14.4 from the CLI: a truncated cache file is rebaked (exit 0), one warning line."""
    exe = Path(sys.executable).with_name("satbake")
    args = [str(exe), "bake", str(EXAMPLE_PROBE), "-o", str(tmp_path / "o"), "--json"]
    args += ["--face-size", "16", "--backend", "cpu", "--orders", "1,2", "--jobs", "1"]
    args += ["--outputs", "faces,sat,brdf_lut", "--brdf-lut-size", "8", "--brdf-lut-samples", "64"]
    env = {**os.environ, "SATBAKE_LUT_CACHE": str(tmp_path / "lut")}
    first = subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)
    assert first.returncode == 0, first.stderr
    out = tmp_path / "o" / "courtyard"
    _cache4_damage(_cache4_entry(tmp_path / "o" / ".satbake-cache") / "sat_order2.exr", "truncate")
    run = subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["results"][0]["outcome"] == "baked"
    lines = [line for line in run.stderr.splitlines() if "warning" in line]
    assert len(lines) == 1 and "courtyard.exr" in lines[0] and "sat_order2.exr" in lines[0]
    assert _cache4_files(out) == cache4


def test_cache4_hashing_a_typical_bake_is_cheap(tmp_path):
    """#14.4: the sha256 checks cost well under a second for tens of MB (a default bake: 77 MB)."""
    rng = np.random.default_rng(4)
    files = []
    for i in range(8):
        files.append(tmp_path / f"f{i}.bin")
        files[-1].write_bytes(rng.bytes(5 << 20))
    start = time.perf_counter()
    for path in files:
        file_sha256(path)
    elapsed = time.perf_counter() - start
    assert elapsed < 1.0, f"40 MB hashed in {elapsed:.3f} s"
    print(f"\nsha256 of 40 MB in 8 files: {elapsed * 1e3:.0f} ms ({40 / elapsed:.0f} MB/s)")
