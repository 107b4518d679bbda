"""Issue #14 [hardening] item 10 (doubtful cases, decided in docs/decisions.md): a glob never
bakes satbake's own files under OUT or the cache; other files under OUT still bake
(satbake.service.batch).
"""

from __future__ import annotations

import json

import numpy as np

from tests.helpers.hardening import NO_CONFIG_BAKE, run_satbake, write_probe


def test_d10_recursive_glob_over_out_skips_satbakes_own_files(tmp_path):
    """#14.10: ``**/*.exr`` over a tree holding OUT: only the real probe baked, a note per skip,
    the first bake's outputs byte-identical, exit 0; a cache folder elsewhere is skipped too."""
    write_probe(tmp_path / "sky.exr", np.full((16, 32, 3), 1.5))
    args = [*NO_CONFIG_BAKE, "--outputs", "faces,irradiance", "--format", "exr", "--json"]
    first = run_satbake("bake", "sky.exr", "-o", "out", *args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    before = {
        p.relative_to(tmp_path).as_posix(): p.read_bytes()
        for p in sorted((tmp_path / "out").rglob("*"))
        if p.is_file()
    }
    assert any(name.startswith("out/sky/") and name.endswith(".exr") for name in before)
    again = run_satbake("bake", "**/*.exr", "-o", "out", *args, "--force", cwd=tmp_path)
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
    third = run_satbake("bake", "sky.exr", "-o", "out2", *args, *cache, cwd=tmp_path)
    assert third.returncode == 0, third.stderr
    (tmp_path / "cache" / "planted.exr").parent.mkdir(exist_ok=True)
    write_probe(tmp_path / "cache" / "planted.exr", np.full((16, 32, 3), 1.0))
    globs = ["cache/**/*.exr", "sky.exr"]
    fourth = run_satbake("bake", *globs, "-o", "out2", *args, *cache, cwd=tmp_path)
    assert fourth.returncode == 0, fourth.stderr
    assert [r["probe"] for r in json.loads(fourth.stdout)["results"]] == ["sky.exr"]
    assert "cache/planted.exr: skipped" in fourth.stderr


def test_d10_probes_in_plain_subfolders_of_out_still_bake(tmp_path):
    """#14.10: ``-o .`` with probes in ``probes/``: only satbake's folders are skipped."""
    write_probe(tmp_path / "probes" / "sky.exr", np.full((16, 32, 3), 1.0))
    run = run_satbake("bake", "probes/*.exr", "-o", ".", *NO_CONFIG_BAKE, "--json", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert [r["probe"] for r in json.loads(run.stdout)["results"]] == ["probes/sky.exr"]
    assert "skipped" not in run.stderr
