"""Issue #14 [hardening] items 2 and 3: output folder names (satbake.service.naming)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from satbake.config import CACHE_DIRNAME
from satbake.service import naming
from tests.helpers.hardening import FAST_BAKE, constant_probe, file_tree, run_satbake

_NAMING_PROPS = settings(
    derandomize=True,
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def _naming_cli(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return run_satbake("bake", *args, *FAST_BAKE, "--json", cwd=cwd)


def test_naming_dot_stems_never_bake_into_out_and_keep_earlier_results(tmp_path):
    """#14.2: ``..exr`` (stem ``.``) and ``...exr`` (stem ``..``) get ordinary folders in OUT."""
    out = tmp_path / "out"
    constant_probe(tmp_path / "sky.exr", 1.0)
    first = _naming_cli(tmp_path, "sky.exr", "-o", "out")
    assert first.returncode == 0, first.stderr
    before = file_tree(out)
    cache_before = {p.relative_to(out) for p in (out / CACHE_DIRNAME).rglob("*") if p.is_file()}
    assert cache_before
    assert "sky/manifest.json" in before
    constant_probe(tmp_path / "..exr", 2.0)
    constant_probe(tmp_path / "...exr", 3.0)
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
    after = file_tree(out)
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
        constant_probe(tmp_path / name, float(value))
    monkeypatch.chdir(tmp_path)
    code = main(["bake", *probes, "-o", "out", *FAST_BAKE, "--json"])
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
