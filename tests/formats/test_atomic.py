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


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_atomic_files_get_the_umask_like_open_and_never_change_it(tmp_path, monkeypatch, umask):
    """Published files have the mode ``open()`` gives (0o666 less the umask), private cache
    files 0o600, and the process umask is never touched: threads creating files meanwhile keep
    their modes (decision 39; an umask(0) window once gave another thread's files 0o666)."""
    previous = os.umask(umask)
    try:

        def no_umask(_mask):
            raise AssertionError("AtomicFile changed the process umask")

        monkeypatch.setattr(os, "umask", no_umask)
        atomic.atomic_write(tmp_path / "public.bin", b"x")
        with atomic.AtomicFile(tmp_path / "private.npz", mode=0o600) as file:
            file.write(b"y")
        with atomic.atomic_path(tmp_path / "by-name.png") as temporary:
            temporary.write_bytes(b"z")
        monkeypatch.undo()
    finally:
        os.umask(previous)
    assert (tmp_path / "public.bin").stat().st_mode & 0o777 == 0o666 & ~umask
    assert (tmp_path / "by-name.png").stat().st_mode & 0o777 == 0o666 & ~umask
    assert (tmp_path / "private.npz").stat().st_mode & 0o777 == 0o600
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["by-name.png", "private.npz", "public.bin"]


def test_an_aborted_atomic_file_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "chain.ktx2"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic.AtomicFile(target) as file:
        file.write(b"new, half")
        raise RuntimeError("disk on fire")
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["chain.ktx2"]
