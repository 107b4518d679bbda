"""Atomic output folders and JSON writes (satbake.formats.atomic)."""

from __future__ import annotations

import os

import pytest

from satbake.errors import OutputError
from satbake.formats import atomic


def test_staged_directory_appears_only_when_complete(tmp_path):
    dest = tmp_path / "out" / "probe"
    with atomic.staged_directory(dest) as staging:
        (staging / "a.txt").write_text("x")
        assert not dest.exists(), "nothing visible under the final name while writing"
    assert (dest / "a.txt").read_text() == "x"
    assert [p.name for p in dest.parent.iterdir()] == ["probe"], "no staging leftovers"


def test_staged_directory_failure_leaves_nothing_and_keeps_the_old_result(tmp_path):
    dest = tmp_path / "new" / "probe"
    with pytest.raises(RuntimeError), atomic.staged_directory(dest) as staging:
        (staging / "half.exr").write_text("partial")
        raise RuntimeError("disk full")
    assert not (tmp_path / "new").exists(), "a folder the failed bake created is removed"
    old = tmp_path / "old"
    with atomic.staged_directory(old) as staging:
        (staging / "v").write_text("1")
    with pytest.raises(RuntimeError), atomic.staged_directory(old) as staging:
        (staging / "v").write_text("2")
        raise RuntimeError("boom")
    assert (old / "v").read_text() == "1"
    assert os.listdir(tmp_path) == ["old"]


def test_write_json_reports_the_file_on_failure(tmp_path):
    missing = tmp_path / "no-such-folder" / "m.json"
    with pytest.raises(OutputError, match=r"m\.json"):
        atomic.write_json(missing, {"a": 1})
