"""Issue #14 [hardening]: the fuzz and fault suite; one section per defect."""

from __future__ import annotations

import json
import logging
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from satbake_cli import main

from satbake.config import CACHE_DIRNAME
from satbake.manifest import read_manifest
from satbake.pipeline import engine_stage as engine_outputs
from satbake.pipeline.cache import CHECKSUMS_NAME, file_sha256
from satbake.pipeline.flow import bake
from satbake.pipeline.scene import analyse_scene
from satbake.service import naming
from satbake.settings import Settings
from tests.helpers import faults
from tests.helpers.paths import EXAMPLE_PROBE

# --- items 2 and 3: output folder names (satbake.service.naming) ----------------------------------

_NAMING_PROPS = settings(
    derandomize=True,
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
_NAMING_BAKE = ["--face-size", "16", "--orders", "1", "--backend", "cpu", "--jobs", "1"]


def _naming_probe(path: Path, value: float) -> Path:
    from tests.helpers.probes import write_image

    path.parent.mkdir(parents=True, exist_ok=True)
    return write_image(path, np.full((8, 16, 3), value, np.float32))


def _naming_cli(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("satbake")
    return subprocess.run(
        [str(exe), "bake", *args, *_NAMING_BAKE, "--json"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=60,
    )


def _naming_tree(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and CACHE_DIRNAME not in p.parts
    }


def test_naming_dot_stems_never_bake_into_out_and_keep_earlier_results(tmp_path):
    """#14.2: ``..exr`` (stem ``.``) and ``...exr`` (stem ``..``) get ordinary folders in OUT."""
    out = tmp_path / "out"
    _naming_probe(tmp_path / "sky.exr", 1.0)
    first = _naming_cli(tmp_path, "sky.exr", "-o", "out")
    assert first.returncode == 0, first.stderr
    before = _naming_tree(out)
    cache_before = {p.relative_to(out) for p in (out / CACHE_DIRNAME).rglob("*") if p.is_file()}
    assert cache_before
    assert "sky/manifest.json" in before
    _naming_probe(tmp_path / "..exr", 2.0)
    _naming_probe(tmp_path / "...exr", 3.0)
    done = _naming_cli(tmp_path, "..exr", "...exr", "-o", "out")
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    summary = json.loads(done.stdout)
    folders = [Path(r["out"]) for r in summary["results"]]
    assert [f.name for f in folders] == ["probe-2", "probe"]
    for folder, result in zip(folders, summary["results"], strict=True):
        assert folder.parent == Path("out"), folder
        assert not folder.name.startswith(".")
        assert (tmp_path / folder / "manifest.json").is_file()
        assert "not a safe folder name" in result["renamed"]
        assert f"satbake: note: {result['probe']}: output folder renamed" in done.stderr
    assert summary["summary"]["renamed"] == 2
    after = _naming_tree(out)
    assert {k: v for k, v in after.items() if k in before} == before  # sky intact
    cache_after = {p.relative_to(out) for p in (out / CACHE_DIRNAME).rglob("*") if p.is_file()}
    assert cache_before <= cache_after  # and its cache entries
    hidden = [p.name for p in out.iterdir() if p.name.startswith(".")]
    assert hidden == [CACHE_DIRNAME]  # no staging or .old folder left
    # Deterministic: the same inputs bake into the same folders again, unchanged.
    again = _naming_cli(tmp_path, "...exr", "..exr", "-o", "out")
    assert again.returncode == 0, again.stderr
    redo = {r["probe"]: (r["out"], r["outcome"]) for r in json.loads(again.stdout)["results"]}
    assert redo == {r["probe"]: (r["out"], "unchanged") for r in summary["results"]}


def test_naming_collisions_give_every_probe_its_own_folder(tmp_path, capsys, monkeypatch):
    """#14.3: ``A/d/x.exr B/d/x.exr C/d_x-2.exr``: three probes, three folders, none overwritten."""
    from satbake_cli import main

    probes = ["A/d/x.exr", "B/d/x.exr", "C/d_x-2.exr"]
    for value, name in enumerate(probes, 1):
        _naming_probe(tmp_path / name, float(value))
    monkeypatch.chdir(tmp_path)
    code = main(["bake", *probes, "-o", "out", *_NAMING_BAKE, "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    outs = {r["probe"]: Path(r["out"]).name for r in summary["results"]}
    assert outs == {"A/d/x.exr": "A_d_x", "B/d/x.exr": "B_d_x", "C/d_x-2.exr": "d_x-2"}
    assert summary["summary"]["baked"] == 3
    assert summary["summary"]["renamed"] == 2
    assert "renamed" not in summary["results"][2]
    assert "shared by 2 probes" in summary["results"][0]["renamed"]
    folders = sorted(p.name for p in (tmp_path / "out").iterdir() if not p.name.startswith("."))
    assert folders == ["A_d_x", "B_d_x", "d_x-2"]
    for probe, folder in outs.items():  # each folder records its own probe
        manifest = json.loads((tmp_path / "out" / folder / "manifest.json").read_text())
        assert probe in json.dumps(manifest)


def test_naming_a_cache_folder_inside_out_is_reserved(tmp_path):
    names = naming.plan(
        ["cache.exr", "Cache.hdr", "sky.exr"], naming.reserved_in(tmp_path, tmp_path / "cache")
    )
    assert [n.name for n in names] == ["cache-3", "Cache-2", "sky"]
    assert names[0].renamed == "'cache' is reserved"
    assert naming.reserved_in(tmp_path, tmp_path.parent / "elsewhere", None) == []


_NAMING_PIECE = st.one_of(
    st.sampled_from(
        [
            ".",
            "..",
            "...",
            "",
            "-",
            "x",
            "X",
            "sky",
            "Sky",
            "SKY",
            "d",
            "d_x",
            "d_x-2",
            "x-2",
            "x-3",
            "probe",
            "probe-2",
            "cache",
            ".satbake-cache",
            "nul",
            "CON",
            "com1.x",
            "é",
            "e\u0301",
            "ß",
            "ss",
            "ﬁ",
            "fi",
            "a b",
            "a\\b",
            "a\x00b",
            "\u200b",
            "x.",
            ". x",
            "A_d_x",
            "a" * 130,
            "é" * 70,
        ]
    ),
    st.text(min_size=0, max_size=12),
)
_NAMING_PATH = st.tuples(
    st.lists(_NAMING_PIECE, max_size=3),
    _NAMING_PIECE,
    st.sampled_from([".exr", ".hdr", ".EXR", "", ".{face}.exr", "_{face}.exr"]),
).map(
    lambda t: "/".join(
        [*[p.replace("/", "_") or "d" for p in t[0]], (t[1] + t[2]).replace("/", "_")]
    )
)


def _naming_check(probes, reserved):
    root = Path("/srv/out")
    names = naming.plan(probes, reserved)
    assert [n.probe for n in names] == probes
    keys = [naming.key(n.name) for n in names]
    assert len(set(keys)) == len(keys), names  # no two probes share a folder (case-folded too)
    reserved_keys = {naming.key(r) for r in reserved}
    for n in names:
        target = root / n.name
        assert target.parent == root and Path(os.path.normpath(target)) == target
        assert n.name not in ("", ".", "..") and not n.name.startswith((".", "-"))
        assert "/" not in n.name and "\\" not in n.name and "\x00" not in n.name
        assert n.name.isprintable() and len(n.name.encode()) <= naming.MAX_NAME_BYTES
        assert naming.key(n.name) not in reserved_keys
        assert n.name.partition(".")[0].casefold() not in {"con", "nul", "com1", "prn", "aux"}
        assert bool(n.renamed) == (n.name != n.stem)
    return names


@_NAMING_PROPS
@given(
    st.lists(_NAMING_PATH, min_size=1, max_size=12),
    st.lists(st.sampled_from(["cache", "probe", "x", "Sky"]), max_size=2),
    st.randoms(use_true_random=False),
)
def test_naming_property_unique_safe_and_deterministic(probes, reserved, random):
    assume(probes)
    names = _naming_check(probes, reserved)
    assert naming.plan(probes, reserved) == names  # deterministic
    shuffled = list(probes)
    random.shuffle(shuffled)
    # The same set in another order gives every path the same folder(s).
    mapping = sorted((n.probe, n.name) for n in names)
    assert sorted((n.probe, n.name) for n in _naming_check(shuffled, reserved)) == mapping


# --- issue #14 items 6 and 7: signals leave no staging; FIFOs never hang ------------------------
# Real `satbake bake` processes; every file is made here.  A bake holds flock on its staging
# folder; every bake start sweeps the staging folders no live process holds.


_ROOT67 = Path(__file__).resolve().parents[1]
_FAST67 = ["--face-size", "16", "--backend", "cpu"]


def _probe67(folder: Path, name: str, scale: float = 1.0) -> Path:
    import numpy as np

    from tests.helpers.probes import equirect_image, smooth, write_image

    folder.mkdir(parents=True, exist_ok=True)
    image = (equirect_image(smooth, 32) * scale).astype(np.float32)
    return write_image(folder / name, image)


def _cli67(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    environment = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(_ROOT67), str(_ROOT67 / "cli")]),
        **(env or {}),
    }
    return subprocess.Popen(
        [sys.executable, "-m", "satbake_cli", *args],
        env=environment,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _run67(*args: str, timeout: float = 60) -> tuple[int, str, str]:
    proc = _cli67(*args)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError(f"satbake {' '.join(args)}: still running after {timeout} s") from None
    return proc.returncode, out, err


def _staging67(out: Path) -> list[Path]:
    return sorted(p for p in out.iterdir() if p.name.endswith((".partial", ".claim")))


def _snapshot67(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _wait_half_written67(out: Path, proc: subprocess.Popen[str], count: int = 1) -> None:
    """Until ``count`` staging folders hold their first EXR (the slow fault sleeps there)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if len(list(out.glob(".*.partial/*.exr.slow"))) >= count:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"no half-written staging folder in {out} within 60 s")


@pytest.fixture
def earlier67(tmp_path: Path) -> tuple[Path, Path, dict[str, bytes]]:
    """OUT holding an earlier result (``first``), and that result's bytes."""
    out = tmp_path / "out"
    first = _probe67(tmp_path / "in", "first.exr")
    code, _, err = _run67("bake", str(first), "-o", str(out), *_FAST67)
    assert code == 0, err
    return tmp_path, out, _snapshot67(out / "first")


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_sigterm_mid_bake_exits_130_and_leaves_no_staging(earlier67, jobs):
    tmp_path, out, before = earlier67
    probes = [_probe67(tmp_path / "in", f"late{n}.exr", 2.0 + n) for n in range(int(jobs))]
    proc = _cli67(
        "bake", *map(str, probes), "-o", str(out), "-j", jobs, *_FAST67,
        env=faults.env(slow=60),
    )  # fmt: skip
    _wait_half_written67(out, proc, count=int(jobs))
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "satbake: interrupted" in err
    assert _staging67(out) == []
    assert not any((out / p.stem).exists() for p in probes)  # nothing half-made published
    assert _snapshot67(out / "first") == before


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_sigkill_mid_bake_staging_is_swept_by_the_next_bake(earlier67, jobs):
    tmp_path, out, before = earlier67
    probes = [_probe67(tmp_path / "in", f"late{n}.exr", 2.0 + n) for n in range(int(jobs))]
    args = ["bake", *map(str, probes), "-o", str(out), "-j", jobs, *_FAST67]
    proc = _cli67(*args, env=faults.env(slow=60))
    _wait_half_written67(out, proc, count=int(jobs))
    proc.kill()  # the workers die with it (PR_SET_PDEATHSIG)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert len(_staging67(out)) == int(jobs)  # what SIGKILL leaves: nothing runs on SIGKILL
    assert not any((out / p.stem).exists() for p in probes)
    code, _, err = _run67(*args)
    assert code == 0, err
    assert _staging67(out) == []
    assert all((out / p.stem / "manifest.json").is_file() for p in probes)
    assert _snapshot67(out / "first") == before


def test_a_live_concurrent_bakes_staging_is_not_swept(earlier67):
    tmp_path, out, before = earlier67
    late = _probe67(tmp_path / "in", "late.exr", 3.0)
    stale = out / ".gone.x1y2z3.partial"  # a killed bake's leftover: nobody holds its lock
    stale.mkdir()
    (stale / "faces.exr").write_bytes(b"v/1\x01half")
    live = _cli67("bake", str(late), "-o", str(out), *_FAST67, env=faults.env(slow=60))
    try:
        _wait_half_written67(out, live)
        (held,) = [p for p in _staging67(out) if p != stale]
        other = _probe67(tmp_path / "in", "other.exr", 0.5)
        code, _, err = _run67("bake", str(other), "-o", str(out), *_FAST67)
        assert code == 0, err
        assert not stale.exists()  # swept
        assert held.is_dir() and any(held.glob("*.exr.slow"))  # the live bake's, untouched
        assert live.poll() is None
    finally:
        live.send_signal(signal.SIGTERM)
        _, err = live.communicate(timeout=60)
    assert live.returncode == 130, err
    assert _staging67(out) == []
    assert (out / "other" / "manifest.json").is_file()
    assert _snapshot67(out / "first") == before


@pytest.mark.parametrize(
    "extra", [[], ["--no-cache"], ["-j", "2"]], ids=["cache", "no-cache", "j2"]
)
def test_a_fifo_beside_a_good_probe_fails_by_name_and_the_good_one_bakes(tmp_path, extra):
    good = _probe67(tmp_path / "in", "good.exr")
    fifo = tmp_path / "in" / "probe.exr"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    code, _, err = _run67("bake", str(good), str(fifo), "-o", str(out), *_FAST67, *extra)
    assert code == 6, err
    lines = [line for line in err.splitlines() if line.startswith("satbake: error:")]
    assert lines == [f"satbake: error: {fifo}: not a regular file (a FIFO)"]
    assert (out / "good" / "manifest.json").is_file()
    assert not (out / "probe").exists() and _staging67(out) == []


@pytest.mark.parametrize("form", ["glob", "folder"])
def test_a_fifo_matched_by_a_glob_or_in_a_folder_fails_by_name(tmp_path, form):
    _probe67(tmp_path / "in", "good.exr")
    fifo = tmp_path / "in" / "probe.exr"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    source = str(tmp_path / "in" / "*.exr") if form == "glob" else str(tmp_path / "in")
    code, _, err = _run67("bake", source, "-o", str(out), *_FAST67)
    assert code == 6, err
    lines = [line for line in err.splitlines() if line.startswith("satbake: error:")]
    assert lines == [f"satbake: error: {fifo}: not a regular file (a FIFO)"]
    assert (out / "good" / "manifest.json").is_file()


def test_a_fifo_alone_fails_with_exit_3_within_the_timeout(tmp_path):
    fifo = tmp_path / "probe.exr"
    os.mkfifo(fifo)
    code, _, err = _run67("bake", str(fifo), "-o", str(tmp_path / "out"), *_FAST67)
    assert code == 3, err
    assert err.strip() == f"satbake: error: {fifo}: not a regular file (a FIFO)"
    code, _, err = _run67("info", str(fifo))
    assert code == 3, err
    assert err.strip() == f"satbake: error: {fifo}: not a regular file (a FIFO)"


def test_watch_once_ignores_a_fifo_by_name_and_bakes_the_rest(tmp_path):
    import json

    inbox = tmp_path / "inbox"
    _probe67(inbox, "good.exr")
    os.mkfifo(inbox / "fifo.exr")
    out = tmp_path / "out"
    code, _, err = _run67(
        "watch", str(inbox), "-o", str(out), "--once", "--poll", "--settle", "0.2", *_FAST67
    )
    assert code == 0, err
    events = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    ignored = [e for e in events if e["event"] == "ignored"]
    assert [(e["name"], e["why"]) for e in ignored] == [("fifo.exr", "not a regular file")]
    assert (out / "good" / "manifest.json").is_file()


# --- issue #14 item 4: cache entries verified by content hash (satbake.pipeline.cache) ------------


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


# --- issue #14 item 8: scene texture reads confined, non-blocking, size-capped (satbake.pipeline.sc

_TEX8_BAKE = ["--face-size", "16", "--orders", "1", "--backend", "cpu", "--jobs", "1", "--json"]


def _tex8_png(path: Path, g: float, b: float) -> Path:
    """An 8x8 RGB8 metallic-roughness PNG: G (roughness) = g, B (metallic) = b everywhere."""
    from tests.helpers.probes import write_image

    pixels = np.empty((8, 8, 3), np.float32)
    pixels[..., 0], pixels[..., 1], pixels[..., 2] = 1.0, g, b
    return write_image(path, pixels, "uint8")


def _tex8_huge_png(path: Path, size: int) -> Path:
    """A PNG of a few hundred bytes whose header declares size x size RGBA8."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        return struct.pack(">I", len(data)) + kind + data + crc

    header = struct.pack(">IIBBBBB", size, size, 8, 6, 0, 0, 0)
    rows = zlib.compress(b"\0" * (1 + 4 * size) * 4)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", rows)
    path.write_bytes(data + chunk(b"IEND", b""))
    return path


def _tex8_scene(folder: Path, uri: str | None = None) -> Path:
    """folder/level.gltf: one metal (roughness 0.5, metallic 1) with a texture beside it
    (G 0.4, B 1: it reads as roughness 0.2, no diffuse); ``uri`` replaces the texture's URI."""
    from tests.helpers.scenes import Mat, build_scene

    folder.mkdir(parents=True, exist_ok=True)
    texture = _tex8_png(folder.parent / f"{folder.name}-src.png", 0.4, 1.0)
    path = build_scene(folder / "level.gltf", [Mat("metal", 0.5, 1.0, texture=texture)])
    if uri is not None:
        gltf = json.loads(path.read_text())
        gltf["images"][0]["uri"] = uri
        path.write_text(json.dumps(gltf))
    return path


def _tex8_bake(
    tmp: Path, scene: Path, *extra: str
) -> tuple[subprocess.CompletedProcess[str], float]:
    import time

    from tests.helpers.probes import write_image

    tmp.mkdir(parents=True, exist_ok=True)
    probe = write_image(tmp / "sky.exr", np.full((8, 16, 3), 0.5, np.float32))
    exe = Path(sys.executable).with_name("satbake")
    args = [str(exe), "bake", str(probe), "-o", str(tmp / "out"), "--scene", str(scene)]
    start = time.monotonic()
    run = subprocess.run([*args, *_TEX8_BAKE, *extra], capture_output=True, text=True, timeout=60)
    return run, time.monotonic() - start


def _tex8_refused(tmp: Path, scene: Path, uri: str, why: str, *extra: str) -> None:
    """The bake succeeds; one note names the texture and why; the material gets its full range."""
    run, seconds = _tex8_bake(tmp, scene, *extra)
    assert run.returncode == 0, run.stderr
    assert seconds < 60
    result = json.loads(run.stdout)
    assert result["results"][0]["ok"] and (tmp / "out" / "sky" / "manifest.json").is_file()
    info = result["scene"]
    assert info["roughness"] == [[0.0, 0.5]] and info["diffuse"] is True, info
    (note,) = [n for n in info["notes"] if "not read" in n]
    assert uri in note and why in note and "full range" in note, note
    lines = [line for line in run.stderr.splitlines() if "not read" in line]
    assert len(lines) == 1 and lines[0].startswith("satbake: note: ") and uri in lines[0], lines


def test_tex8_a_texture_beside_the_scene_is_still_read(tmp_path):
    """#14.8: a texture inside the scene's folder (a subfolder too) is read as before."""
    scene = _tex8_scene(tmp_path / "scene")
    run, _ = _tex8_bake(tmp_path, scene)
    assert run.returncode == 0, run.stderr
    info = json.loads(run.stdout)["scene"]
    assert info["roughness"] == [[round(0.5 * round(0.4 * 255) / 255, 6)] * 2], info
    assert info["diffuse"] is False and info["notes"] == [], info
    assert "note" not in run.stderr
    (tmp_path / "scene" / "tex").mkdir()
    _tex8_png(tmp_path / "scene" / "tex" / "mr.png", 0.4, 1.0)
    scene = _tex8_scene(tmp_path / "scene", "tex/mr.png")
    from satbake.pipeline.scene import analyse_scene

    needs = analyse_scene(scene)
    assert needs.notes == () and needs.diffuse is False, needs.notes


def test_tex8_a_relative_path_outside_the_folder_is_not_read(tmp_path):
    """#14.8: `../outside.png` (a readable PNG) is not read: note, full range, the bake goes on."""
    _tex8_png(tmp_path / "outside.png", 0.4, 1.0)
    scene = _tex8_scene(tmp_path / "scene", "../outside.png")
    _tex8_refused(tmp_path, scene, "../outside.png", "outside the scene's folder")


def test_tex8_an_absolute_path_is_not_read(tmp_path):
    """#14.8: absolute URIs (a PNG elsewhere, /etc/passwd, /dev/zero) are not read."""
    outside = _tex8_png(tmp_path / "outside.png", 0.4, 1.0)
    for i, uri in enumerate([str(outside), "/etc/passwd", "/dev/zero"]):
        scene = _tex8_scene(tmp_path / f"scene{i}", uri)
        _tex8_refused(tmp_path / f"run{i}", scene, uri, "outside the scene's folder")


def test_tex8_a_symlink_that_escapes_the_folder_is_not_read(tmp_path):
    """#14.8: a link in the folder to a file (or /dev/zero) outside it is resolved and refused."""
    outside = _tex8_png(tmp_path / "outside.png", 0.4, 1.0)
    for i, target in enumerate([outside, Path("/dev/zero")]):
        scene = _tex8_scene(tmp_path / f"scene{i}", "link.png")
        (scene.parent / "link.png").symlink_to(target)
        _tex8_refused(tmp_path / f"run{i}", scene, "link.png", "outside the scene's folder")
    # a link that stays inside the folder is followed
    scene = _tex8_scene(tmp_path / "inside", "link.png")
    (scene.parent / "link.png").symlink_to(scene.parent / "level_mr0.png")
    from satbake.pipeline.scene import analyse_scene

    assert analyse_scene(scene).notes == ()


def test_tex8_a_fifo_texture_never_hangs(tmp_path):
    """#14.8: a FIFO inside the folder is refused by stat before any open (60 s bound)."""
    scene = _tex8_scene(tmp_path / "scene", "pipe.png")
    os.mkfifo(scene.parent / "pipe.png")
    _tex8_refused(tmp_path, scene, "pipe.png", "not a regular file (a FIFO)")


def test_tex8_a_huge_declared_size_is_refused_from_the_header(tmp_path):
    """#14.8: a tiny PNG declaring 8192x8192 RGBA (1 GiB of float32) is not decoded under
    --max-memory 256M (cap 64 MiB); 12000x12000 (2.1 GiB) is refused at the default 4G (cap
    1 GiB). (OpenImageIO itself rejects PNG headers of 1 GiB or more of 8-bit pixels.)"""
    scene = _tex8_scene(tmp_path / "a", "huge.png")
    huge = _tex8_huge_png(scene.parent / "huge.png", 8192)
    assert huge.stat().st_size < 64 << 10
    _tex8_refused(
        tmp_path / "r1", scene, "huge.png", "over the texture cap", "--max-memory", "256M"
    )
    scene = _tex8_scene(tmp_path / "b", "huge.png")
    _tex8_huge_png(scene.parent / "huge.png", 12000)
    _tex8_refused(tmp_path / "r2", scene, "huge.png", "over the texture cap")


def test_tex8_the_cap_follows_the_memory_budget_and_bounds_data_uris(tmp_path):
    """#14.8: cap = max_memory / 4 (4G default); a data URI over it is not decoded."""
    import base64

    from satbake.pipeline.scene import analyse_scene, texture_cap

    assert texture_cap() == texture_cap(None) == 1 << 30
    assert texture_cap(256 << 20) == 64 << 20
    png = _tex8_png(tmp_path / "t.png", 0.4, 1.0).read_bytes()
    scene = _tex8_scene(tmp_path / "s", "data:image/png;base64," + base64.b64encode(png).decode())
    assert analyse_scene(scene).notes == ()  # an 8x8 data URI within the cap is read
    needs = analyse_scene(scene, max_memory=4 * 100)  # cap 100 B: the URI's payload is over it
    (note,) = needs.notes
    assert "data URI" in note and "over the texture cap" in note and needs.diffuse, note
    needs = analyse_scene(scene, max_memory=4 * 1000)  # the payload fits, 8x8x3x4 = 768 B fits
    assert needs.notes == ()
    needs = analyse_scene(scene, max_memory=4 * 700)  # the bytes fit, the decode does not
    (note,) = needs.notes
    assert "8x8x3 decodes to 768 B" in note, note


def test_tex8_a_buffer_uri_outside_the_folder_is_not_read(tmp_path):
    """#14.8: an image in a buffer view of a buffer whose URI is `../outside.bin` is refused."""
    from satbake.pipeline.scene import analyse_scene

    data = _tex8_png(tmp_path / "outside.png", 0.4, 1.0).read_bytes()
    (tmp_path / "outside.bin").write_bytes(data)
    scene = _tex8_scene(tmp_path / "s")
    gltf = json.loads(scene.read_text())
    gltf["buffers"].append({"uri": "../outside.bin", "byteLength": len(data)})
    gltf["bufferViews"].append({"buffer": 1, "byteOffset": 0, "byteLength": len(data)})
    gltf["images"][0] = {"bufferView": len(gltf["bufferViews"]) - 1, "mimeType": "image/png"}
    scene.write_text(json.dumps(gltf))
    needs = analyse_scene(scene)
    (note,) = needs.notes
    assert "not read" in note and "outside the scene's folder" in note and needs.diffuse, note


# --- issue #14 items 9 and 5: one-line errors at parse time; NaN material factors ---------------


_H9_BAKE = ["--face-size", "16", "--orders", "1", "--backend", "cpu", "--jobs", "1"]


def _h9_probe(folder: Path) -> Path:
    from tests.helpers.probes import write_image

    return write_image(folder / "sky.exr", np.full((8, 16, 3), 1.0, np.float32))


def _h9_run(capsys, *args: str) -> tuple[int, str]:
    """``satbake ARGS`` in process: (exit code, its one error line); fails on a traceback."""
    code = main(list(args))
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("satbake: error:")]
    assert len(errors) == 1, err
    return code, errors[0]


def _h9_bake(capsys, tmp_path: Path, *extra: str) -> tuple[int, str]:
    out = tmp_path / "out"
    code, line = _h9_run(
        capsys, "bake", str(_h9_probe(tmp_path)), "-o", str(out), *_H9_BAKE, *extra
    )
    return code, line


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--ocio-config", "/missing/config.ocio"], "/missing/config.ocio"),
        (["--padding", "-1"], "padding"),
        (["--padding", "99999"], "padding"),
        (["--supersample", "0"], "supersample"),
        (["--max-memory", "0"], "max_memory"),
        (["--max-memory=-5G"], "max_memory"),
    ],
)
def test_h9_bad_setting_flags_exit_2_before_any_bake(tmp_path, capsys, flags, named):
    """#14.9: a bad flag is one line naming the setting, exit 2, and nothing is baked."""
    code, line = _h9_bake(capsys, tmp_path, "--no-config", *flags)
    assert code == 2 and named in line, line
    assert not (tmp_path / "out").exists()


def test_h9_ocio_config_folder_is_a_usage_error(tmp_path, capsys):
    """#14.9: ``--ocio-config`` naming a folder: exit 2, the path named."""
    code, line = _h9_bake(capsys, tmp_path, "--no-config", "--ocio-config", str(tmp_path))
    assert code == 2 and str(tmp_path) in line and "folder" in line, line


def test_h9_plan_cache_variable_not_an_integer_exits_2(tmp_path, capsys, monkeypatch):
    """#14.9: ``SATBAKE_PLAN_CACHE_MIB=abc``: exit 2 naming the variable, nothing baked."""
    monkeypatch.setenv("SATBAKE_PLAN_CACHE_MIB", "abc")
    code, line = _h9_bake(capsys, tmp_path, "--no-config")
    assert code == 2 and "SATBAKE_PLAN_CACHE_MIB" in line and "'abc'" in line, line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("found", ["--config", "discovered"])
def test_h9_binary_garbage_config_file_exits_2_naming_it(tmp_path, capsys, monkeypatch, found):
    """#14.9: a binary-garbage satbake.toml (given or found from the cwd): exit 2, file named."""
    config = tmp_path / "satbake.toml"
    config.write_bytes(bytes(range(128, 256)) * 3 + b"\x00\xff\xfe")
    monkeypatch.chdir(tmp_path)
    extra = ["--config", str(config)] if found == "--config" else []
    code, line = _h9_bake(capsys, tmp_path, *extra)
    assert code == 2 and "satbake.toml" in line and "TOML" in line, line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["0", '"-5G"', '"0M"', "-1"])
def test_h9_nonpositive_max_memory_in_a_config_file_exits_2(tmp_path, capsys, value):
    """#14.9: ``max_memory = 0`` / ``-5G``: exit 2 naming the setting and file, not exit 3."""
    config = tmp_path / "bad.toml"
    config.write_text(f"max_memory = {value}\n")
    code, line = _h9_bake(capsys, tmp_path, "--config", str(config))
    assert code == 2 and "max_memory" in line and "bad.toml" in line, line
    assert not (tmp_path / "out").exists()


def test_h9_nonpositive_max_memory_from_the_environment_exits_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SATBAKE_MAX_MEMORY", "0")
    code, line = _h9_bake(capsys, tmp_path, "--no-config")
    assert code == 2 and "max_memory" in line, line


def test_h9_settings_api_rejects_the_same_values():
    """#14.9: the check lives in Settings, so the API and the daemon refuse them too."""
    from satbake.errors import SettingsError

    for bad in ({"padding": -1}, {"supersample": 0}, {"max_memory": 0}, {"max_memory": -5}):
        with pytest.raises(SettingsError):
            Settings(**bad)
    with pytest.raises(SettingsError, match="ocio_config"):
        Settings(ocio_config="/missing/config.ocio")
    assert Settings(padding=0, supersample=1).padding == 0


@pytest.mark.parametrize("cache", [[], ["--no-cache"]])
@pytest.mark.parametrize("below", [False, True])
def test_h9_out_is_an_existing_file_exits_5(tmp_path, capsys, cache, below):
    """#14.9: OUT (or a folder above it) is a file: exit 5 naming it, with or without the cache;
    the file is left as it was."""
    blocker = tmp_path / "taken"
    blocker.write_bytes(b"not a folder")
    out = blocker / "sub" if below else blocker
    code, line = _h9_run(
        capsys, "bake", str(_h9_probe(tmp_path)), "-o", str(out), *_H9_BAKE, "--no-config", *cache
    )
    assert code == 5 and str(out) in line and "not a folder" in line, line
    assert blocker.read_bytes() == b"not a folder"


def _h9_scene(path: Path, material: str) -> Path:
    """A material library (no meshes: every material counts) holding one material's JSON."""
    path.write_text('{"asset": {"version": "2.0"}, "materials": [' + material + "]}")
    return path


@pytest.mark.parametrize(
    "extensions",
    [
        '{"KHR_materials_clearcoat": 5}',
        '{"KHR_materials_clearcoat": {"clearcoatFactor": "a lot"}}',
        '{"KHR_materials_clearcoat": {"clearcoatFactor": 1, "clearcoatRoughnessFactor": [1]}}',
        '{"KHR_materials_pbrSpecularGlossiness": [1]}',
        '{"KHR_materials_pbrSpecularGlossiness": {"glossinessFactor": "x"}}',
        '{"KHR_materials_pbrSpecularGlossiness": {"diffuseFactor": 3}}',
        '{"KHR_materials_pbrSpecularGlossiness": {"diffuseFactor": ["r", "g", "b", 1]}}',
        '{"KHR_materials_unlit": "yes"}',
    ],
)
def test_h9_malformed_material_extension_exits_3_naming_the_scene(tmp_path, capsys, extensions):
    """#14.9: a malformed ``KHR_materials_*`` extension: exit 3, the scene and material named."""
    scene = _h9_scene(tmp_path / "bad.gltf", '{"name": "chrome", "extensions": ' + extensions + "}")
    code, line = _h9_bake(capsys, tmp_path, "--no-config", "--scene", str(scene))
    assert code == 3 and str(scene) in line and "chrome" in line and "KHR_materials_" in line
    assert not (tmp_path / "out").exists()


def _h9_baked_chain(tmp_path: Path) -> Path:
    out = tmp_path / "out"
    args = ["bake", str(_h9_probe(tmp_path)), "-o", str(out), *_H9_BAKE, "--no-config", "-q"]
    args += ["--outputs", "faces,chain", "--chain-layouts", "dual-paraboloid", "--levels", "2"]
    assert main([*args, "--format", "exr"]) == 0
    return out / "sky"


@pytest.mark.parametrize("damage", ["truncate", "garbage", "one part", "wrong size"])
def test_h9_verify_on_a_damaged_chain_file_exits_3_naming_it(tmp_path, capsys, damage):
    """#14.9: ``satbake verify`` on a damaged chain file (was ``KeyError: 'back'``): exit 3."""
    import OpenEXR

    out = _h9_baked_chain(tmp_path)
    chain = out / "chain_ggx_01_dp.exr"
    if damage == "truncate":
        chain.write_bytes(chain.read_bytes()[:500])
    elif damage == "garbage":
        chain.write_bytes(b"\x76\x2f\x31\x01" + bytes(range(256)) * 4)
    else:
        from satbake.formats.exr import read_exr_parts

        front = read_exr_parts(chain)["front"][0].astype(np.float32)
        side = front.shape[0]
        if damage == "wrong size":
            front = np.ascontiguousarray(front[: side // 2, : side // 2])
        channels = {c: np.ascontiguousarray(front[..., i]) for i, c in enumerate("RGB")}
        if damage == "one part":
            OpenEXR.File({"name": "front"}, channels).write(str(chain))
        else:
            parts = [OpenEXR.Part({"name": n}, channels) for n in ("front", "back")]
            OpenEXR.File(parts).write(str(chain))
    code, line = _h9_run(capsys, "verify", str(out), "--samples", "8")
    assert code == 3 and str(chain) in line, line


def test_h9_verify_still_passes_on_an_intact_bake(tmp_path, capsys):
    out = _h9_baked_chain(tmp_path)
    assert main(["verify", str(out), "--samples", "8"]) == 0
    assert "error" not in capsys.readouterr().err


# item 5: NaN / infinite / out-of-range material factors


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity"])
def test_h5_unknown_roughness_keeps_every_chain_level_with_a_note(tmp_path, value):
    """#14.5: roughness NaN / inf is unknown: the full range [0, 1] (no level skipped), a note."""
    material = '{"name": "brass", "pbrMetallicRoughness": {"roughnessFactor": ' + value + "}}"
    needs = analyse_scene(_h9_scene(tmp_path / "s.gltf", material))
    assert needs.roughness == ((0.0, 1.0),)
    assert any("brass" in n and "roughnessFactor" in n and "unknown" in n for n in needs.notes)
    settings, skipped = needs.apply(Settings())
    assert not [s for s in skipped if s["what"].startswith("chain")], skipped
    assert settings.roughness is None  # every level of the default 6 kept


@pytest.mark.parametrize("value, clamped", [("-1", 0.0), ("5", 1.0), ("1e300", 1.0)])
def test_h5_out_of_range_roughness_is_clamped_with_a_note(tmp_path, value, clamped):
    material = '{"name": "brass", "pbrMetallicRoughness": {"roughnessFactor": ' + value + "}}"
    needs = analyse_scene(_h9_scene(tmp_path / "s.gltf", material))
    assert needs.roughness == ((clamped, clamped),)
    (note,) = [n for n in needs.notes if "roughnessFactor" in n]
    assert "brass" in note and "clamped" in note, note


@pytest.mark.parametrize(
    "material",
    [
        '{"name": "m", "pbrMetallicRoughness": {"metallicFactor": NaN}}',
        '{"name": "m", "extensions": {"KHR_materials_pbrSpecularGlossiness": '
        '{"diffuseFactor": [0, NaN, 0, 1]}}}',
    ],
)
def test_h5_unknown_metallic_or_diffuse_keeps_diffuse_outputs(tmp_path, material):
    """#14.5: NaN metallic / diffuse colour is unknown: diffuse lighting kept, with a note."""
    needs = analyse_scene(_h9_scene(tmp_path / "s.gltf", material))
    assert needs.diffuse is True
    assert any("m:" in n and "unknown" in n for n in needs.notes), needs.notes


@pytest.mark.parametrize(
    "extension, lobe",
    [
        (
            '"KHR_materials_clearcoat": {"clearcoatFactor": 1, "clearcoatRoughnessFactor": NaN}',
            (0.0, 1.0),
        ),
        # an unknown coat factor keeps the coat (its roughness, 0 by default, is known)
        ('"KHR_materials_clearcoat": {"clearcoatFactor": NaN}', (0.0, 0.0)),
        ('"KHR_materials_pbrSpecularGlossiness": {"glossinessFactor": NaN}', (0.0, 1.0)),
    ],
)
def test_h5_unknown_extension_factors_take_the_safe_range(tmp_path, extension, lobe):
    """#14.5: NaN in an extension's factor: the safe choice (full range, coat kept), a note."""
    material = '{"name": "coat", "extensions": {' + extension + "}}"
    needs = analyse_scene(_h9_scene(tmp_path / "s.gltf", material))
    assert lobe in needs.roughness, needs.roughness
    assert any("coat" in n and "unknown" in n for n in needs.notes), needs.notes


def test_h5_cli_prints_the_note_and_bakes_every_level(tmp_path, capsys):
    """#14.5 end to end: the note is on stderr naming the material; no chain level skipped."""
    material = '{"name": "brass", "pbrMetallicRoughness": {"roughnessFactor": NaN}}'
    scene = _h9_scene(tmp_path / "s.gltf", material)
    out = tmp_path / "out"
    args = ["bake", str(_h9_probe(tmp_path)), "-o", str(out), *_H9_BAKE, "--no-config"]
    args += ["--scene", str(scene), "--outputs", "faces,chain", "--levels", "3", "--format", "exr"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert any(
        "note" in line and "brass" in line and "unknown" in line for line in err.splitlines()
    )
    manifest = json.loads((out / "sky" / "manifest.json").read_text())
    levels = sorted({e["roughness"] for e in manifest["files"] if e["role"] == "chain"})
    assert levels == [0.0, 0.5, 1.0]
    assert not math.isnan(sum(levels))


@pytest.mark.parametrize("garble", ["random", "header kept", "pages"])
def test_h9_watch_on_a_garbled_state_database_exits_3_naming_it(tmp_path, garble):
    """#14.9: a garbled daemon state database: exit 3, one line naming it, OUT not locked after."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    inbox.mkdir()
    _h9_probe(inbox)
    exe = Path(sys.executable).with_name("satbake")
    args = [str(exe), "watch", str(inbox), "-o", str(out), "--once", "--settle", "0"]
    args += ["--no-config", "--face-size", "16", "--orders", "1", "--backend", "cpu"]
    state = out / ".satbake-state.sqlite"
    rng = np.random.default_rng(9)
    if garble == "pages":
        first = subprocess.run(args, capture_output=True, text=True, timeout=60)
        assert first.returncode == 0, first.stderr
        data = bytearray(state.read_bytes())
        data[1024:] = b"\xab" * (len(data) - 1024)
        state.write_bytes(bytes(data))
    else:
        out.mkdir()
        head = b"SQLite format 3\x00" if garble == "header kept" else b""
        state.write_bytes(head + rng.bytes(4096))
    run = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert run.returncode == 3, run.stderr
    assert "Traceback" not in run.stderr
    (line,) = [x for x in run.stderr.splitlines() if "error" in x]
    assert str(state) in line and "damaged state database" in line, line


# --- item 1: energy at the poles (satbake.source.resample: exact footprints) ----------------------


def _e1_probe(path: Path, sun_rows: slice | None, background: float, sun: float) -> Path:
    """The issue's probes: 256 x 128, a 3 x 3 sun in the given rows (or one texel in row 0)."""
    from tests.helpers.probes import write_image

    pixels = np.full((128, 256, 3), background, np.float32)
    if sun_rows is None:
        pixels[0, 17] = sun
    else:
        pixels[sun_rows, 100:103] = sun
    return write_image(path, pixels)


def _e1_source_energy(path: Path) -> np.ndarray:
    from satbake.source.probe import load_probe

    return np.asarray(load_probe(path).mean_radiance()) * 4.0 * math.pi


@pytest.mark.parametrize(
    ("name", "rows", "background", "sun"),
    [
        ("noon-sun-rows-0-2", slice(0, 3), 0.01, 5e4),
        ("sun-rows-40-42", slice(40, 43), 0.01, 5e4),
        ("one-texel-in-row-0", None, 1.0, 1e5),
        ("south-pole-rows-125-127", slice(125, 128), 0.01, 5e4),
    ],
)
def test_e1_a_sun_at_the_pole_keeps_its_energy_at_default_settings(
    tmp_path, name, rows, background, sun
):
    """#14.1: the installed CLI at default settings, then ``satbake verify``: the faces hold the
    source's energy (0.5 %: exact footprints keep it to the polygon bound, 2.7e-3, and this sun is
    far from the horizon), every chain level and the irradiance keep it (verify's energy ratio,
    0.5 %: normalised lobes conserve energy), and level 0 is the exact footprint mean (verify's
    64 x 64 pixel-read reference, 1e-4).  Was: faces 48-54 %, verify energy 0.499."""
    probe = _e1_probe(tmp_path / f"{name}.exr", rows, background, sun)
    out = tmp_path / "out"
    exe = Path(sys.executable).with_name("satbake")
    run = subprocess.run(
        [str(exe), "bake", str(probe), "-o", str(out), "--no-config", "--backend", "cpu",
         "--outputs", "chain,irradiance,faces"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    folder = out / name
    from satbake.formats.exr import read_exr_parts
    from satbake.geometry import paraboloid as pb

    manifest = read_manifest(folder)
    assert manifest["resampling"] == "exact-footprints"
    faces = [e for e in manifest["files"] if e["role"] == "face"]
    assert sorted(e["face"] for e in faces) == ["back", "front"]
    parts = read_exr_parts(folder / faces[0]["path"])
    disc = pb.disc_solid_angles(manifest["face_size"], manifest["padding"])
    energy = sum(
        np.einsum("ji,jic->c", disc, np.asarray(parts[e["part"]][0], np.float64)) for e in faces
    )
    source = _e1_source_energy(probe)
    assert np.all(np.abs(energy / source - 1.0) <= 0.005), energy / source

    report = subprocess.run(
        [str(exe), "verify", str(folder), "--json"], capture_output=True, text=True, timeout=120
    )
    assert report.returncode == 0, report.stderr
    checks = json.loads(report.stdout)["checks"]
    assert checks
    for check in checks:
        assert abs(check["energy_ratio"] - 1.0) <= 0.005, check
        if check["level"] == 0:
            assert check["mean"] <= 1e-4, check


# --- item 10: doubtful cases, decided (docs/decisions.md) -----------------------------------------


_D10_BAKE = ["--no-config", "--face-size", "16", "--orders", "1", "--backend", "cpu"]


def _d10_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("satbake")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=60, cwd=cwd)


def _d10_probe(path: Path, pixels: np.ndarray) -> Path:
    from tests.helpers.probes import write_image

    path.parent.mkdir(parents=True, exist_ok=True)
    return write_image(path, np.ascontiguousarray(pixels, np.float32))


def _d10_error_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    (line,) = [x for x in stderr.splitlines() if "error" in x]
    return line


def test_d10_verify_refuses_a_source_changed_since_the_bake(tmp_path):
    """#14.10: verify after the source changed: exit 3, one line naming it; the flag overrides."""
    sky = tmp_path / "sky.exr"
    rng = np.random.default_rng(10)
    _d10_probe(sky, rng.uniform(0.1, 2.0, (16, 32, 3)))
    out = tmp_path / "out"
    bake = _d10_cli("bake", str(sky), "-o", str(out), *_D10_BAKE, "--outputs", "irradiance")
    assert bake.returncode == 0, bake.stderr
    folder = out / "sky"
    assert _d10_cli("verify", str(folder), "--samples", "16").returncode == 0
    _d10_probe(sky, rng.uniform(0.1, 2.0, (16, 32, 3)))  # same size and name, other texels
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    run = _d10_cli("verify", str(folder), "--samples", "16")
    assert run.returncode == 3, run.stderr
    line = _d10_error_line(run.stderr)
    assert str(sky) in line and "changed since the bake" in line, line
    assert "%" not in run.stdout  # no error figures against another image
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before
    anyway = _d10_cli("verify", str(folder), "--samples", "16", "--allow-changed-source")
    assert anyway.returncode == 0, anyway.stderr


def test_d10_recursive_glob_over_out_skips_satbakes_own_files(tmp_path):
    """#14.10: ``**/*.exr`` over a tree holding OUT: only the real probe baked, a note per skip,
    the first bake's outputs byte-identical, exit 0; a cache folder elsewhere is skipped too."""
    _d10_probe(tmp_path / "sky.exr", np.full((16, 32, 3), 1.5))
    args = [*_D10_BAKE, "--outputs", "faces,irradiance", "--format", "exr", "--json"]
    first = _d10_cli("bake", "sky.exr", "-o", "out", *args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    before = {
        p.relative_to(tmp_path).as_posix(): p.read_bytes()
        for p in sorted((tmp_path / "out").rglob("*"))
        if p.is_file()
    }
    assert any(name.startswith("out/sky/") and name.endswith(".exr") for name in before)
    again = _d10_cli("bake", "**/*.exr", "-o", "out", *args, "--force", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "Traceback" not in again.stderr
    results = json.loads(again.stdout)["results"]
    assert [r["probe"] for r in results] == ["sky.exr"], results
    notes = [x for x in again.stderr.splitlines() if "skipped" in x]
    assert notes and all(x.startswith("satbake: note: out/") for x in notes), again.stderr
    folders = {p.name for p in (tmp_path / "out").iterdir() if p.is_dir()}
    assert folders <= {"sky", ".satbake-cache"}, folders  # no folder named after an output
    for name, data in before.items():
        if name.endswith(".exr"):
            assert (tmp_path / name).read_bytes() == data, name
    # a --cache-dir outside OUT but under the glob's tree is satbake's too
    cache = ["--cache-dir", "cache"]
    third = _d10_cli("bake", "sky.exr", "-o", "out2", *args, *cache, cwd=tmp_path)
    assert third.returncode == 0, third.stderr
    (tmp_path / "cache" / "planted.exr").parent.mkdir(exist_ok=True)
    _d10_probe(tmp_path / "cache" / "planted.exr", np.full((16, 32, 3), 1.0))
    globs = ["cache/**/*.exr", "sky.exr"]
    fourth = _d10_cli("bake", *globs, "-o", "out2", *args, *cache, cwd=tmp_path)
    assert fourth.returncode == 0, fourth.stderr
    assert [r["probe"] for r in json.loads(fourth.stdout)["results"]] == ["sky.exr"]
    assert "cache/planted.exr: skipped" in fourth.stderr


def test_d10_an_alpha_only_exr_is_refused_not_baked_as_grey(tmp_path):
    """#14.10: an EXR with only an ``A`` (or ``Z``) channel: exit 3, one line, nothing in OUT;
    a lone ``Y`` channel is still grey radiance."""
    from tests.helpers.probes import write_multipart

    out = tmp_path / "out"
    for channel in ("A", "Z"):
        probe = write_multipart(
            tmp_path / f"{channel}.exr", [("", [channel], np.full((16, 32, 1), 2.0))]
        )
        run = _d10_cli("bake", str(probe), "-o", str(out), *_D10_BAKE)
        assert run.returncode == 3, run.stderr
        line = _d10_error_line(run.stderr)
        assert str(probe) in line and "no colour channel" in line, line
        assert not (out / channel).exists()
    grey = write_multipart(tmp_path / "grey.exr", [("", ["Y"], np.full((16, 32, 1), 2.0))])
    run = _d10_cli("bake", str(grey), "-o", str(out), *_D10_BAKE)
    assert run.returncode == 0, run.stderr


def test_d10_one_absurd_texel_is_warned_about_naming_file_and_texel(tmp_path):
    """#14.10: a 1e30 texel mid-image: exit 0 (a warning, not a refusal), one warning line naming
    the file and the texel; a bright but plausible sun (1e6) gives no warning."""
    pixels = np.full((16, 32, 3), 0.5)
    pixels[7, 13] = 1e30
    probe = _d10_probe(tmp_path / "hot.exr", pixels)
    run = _d10_cli("bake", str(probe), "-o", str(tmp_path / "out"), *_D10_BAKE)
    assert run.returncode == 0, run.stderr
    assert "Traceback" not in run.stderr
    lines = [x for x in run.stderr.splitlines() if "texel (x=13, y=7)" in x]
    assert len(lines) == 1 and str(probe) in lines[0] and "energy" in lines[0], run.stderr
    pixels[7, 13] = 1e6
    sun = _d10_probe(tmp_path / "sun.exr", pixels)
    quiet = _d10_cli("bake", str(sun), "-o", str(tmp_path / "out"), *_D10_BAKE)
    assert quiet.returncode == 0, quiet.stderr
    assert "texel (" not in quiet.stderr, quiet.stderr


def test_d10_a_probe_below_the_minimum_size_is_refused(tmp_path):
    """#14.10: a 2x1 (or 4x2, 8x2) equirect: exit 3, one line naming it and the minimum, nothing
    in OUT; 8x4, the documented minimum, bakes.  A cross of 1-texel faces is refused too."""
    out = tmp_path / "out"
    for width, height in ((2, 1), (4, 2), (8, 2)):
        probe = _d10_probe(tmp_path / f"s{width}x{height}.exr", np.ones((height, width, 3)))
        run = _d10_cli("bake", str(probe), "-o", str(out), *_D10_BAKE, "--projection", "equirect")
        assert run.returncode == 3, run.stderr
        line = _d10_error_line(run.stderr)
        assert str(probe) in line and "too small" in line and "8x4" in line, line
        assert not (out / probe.stem).exists()
    cross = _d10_probe(tmp_path / "c.exr", np.ones((3, 4, 3)))
    run = _d10_cli("bake", str(cross), "-o", str(out), *_D10_BAKE, "--projection", "cross-h")
    assert run.returncode == 3, run.stderr
    assert "too small" in _d10_error_line(run.stderr)
    ok = _d10_probe(tmp_path / "s8x4.exr", np.ones((4, 8, 3)))
    run = _d10_cli("bake", str(ok), "-o", str(out), *_D10_BAKE)
    assert run.returncode == 0, run.stderr


def test_d10_bake_into_a_running_daemons_out_is_refused(tmp_path):
    """#14.10: ``satbake bake`` into OUT a live ``satbake watch`` owns: exit 7, one line naming
    OUT, the daemon's result byte-identical; once the daemon stops, the same bake works."""
    import signal
    import time

    inbox, out = tmp_path / "inbox", tmp_path / "out"
    inbox.mkdir()
    _d10_probe(inbox / "sky.exr", np.full((16, 32, 3), 1.0))
    exe = Path(sys.executable).with_name("satbake")
    daemon = subprocess.Popen(
        [str(exe), "watch", str(inbox), "-o", str(out), "--settle", "0", *_D10_BAKE],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        manifest = out / "sky" / "manifest.json"
        while not manifest.exists():
            assert daemon.poll() is None, daemon.stderr.read() if daemon.stderr else ""
            assert time.monotonic() < deadline, "the daemon never baked"
            time.sleep(0.1)
        time.sleep(0.5)  # let the daemon finish its bookkeeping
        before = {
            p.relative_to(out): p.read_bytes() for p in (out / "sky").rglob("*") if p.is_file()
        }
        other = _d10_probe(tmp_path / "sky.exr", np.full((16, 32, 3), 3.0))
        run = _d10_cli("bake", str(other), "-o", str(out), *_D10_BAKE, "--force")
        assert run.returncode == 7, run.stderr
        line = _d10_error_line(run.stderr)
        assert str(out) in line and "satbake watch" in line, line
        after = {
            p.relative_to(out): p.read_bytes() for p in (out / "sky").rglob("*") if p.is_file()
        }
        assert after == before
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=60)
    run = _d10_cli("bake", str(other), "-o", str(out), *_D10_BAKE, "--force")
    assert run.returncode == 0, run.stderr


def test_d10_the_bake_side_lock_name_is_the_daemons():
    """#14.10: ``satbake.formats.atomic`` names the daemon's lock without importing the daemon."""
    from satbake.formats import atomic as staging
    from satbake.service import watch as watchfolder

    assert staging.WATCH_LOCK_NAME == watchfolder.LOCK_NAME


def test_d10_probes_in_plain_subfolders_of_out_still_bake(tmp_path):
    """#14.10: ``-o .`` with probes in ``probes/``: only satbake's folders are skipped."""
    _d10_probe(tmp_path / "probes" / "sky.exr", np.full((16, 32, 3), 1.0))
    run = _d10_cli("bake", "probes/*.exr", "-o", ".", *_D10_BAKE, "--json", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert [r["probe"] for r in json.loads(run.stdout)["results"]] == ["probes/sky.exr"]
    assert "skipped" not in run.stderr
