"""The bake's flow (satbake.pipeline.flow): what each stage hands on, and when the backend lives.

The backend is opened once per bake, for the table and prefilter stages, and closed before the
engine stage and before the staging folder is published: a backend that fails to close fails
the bake with nothing published.  A bake that needs a backend only for its prefilter stage opens
it inside the staging folder, so an unwritable OUT is reported before a missing backend, as
before the restructure.  (Found by the adversarial review of issue #15; decision 39.)
"""

from __future__ import annotations

import pytest

import satbake
from satbake.errors import BackendUnavailable, OutputError
from satbake.manifest import read_manifest
from satbake.sat import backends
from satbake.sat.backends.cpu import CPUBackend
from tests.helpers.paths import EXAMPLE_PROBE

SMALL = dict(face_size=32, backend="cpu")


def test_a_chain_without_layouts_writes_no_chain_files_and_the_rest_still_bakes(tmp_path):
    manifest = satbake.bake(
        EXAMPLE_PROBE,
        tmp_path / "out",
        outputs=("chain", "irradiance", "preview"),
        chain_layouts=(),
        formats=("exr", "ktx2", "dds"),
        **SMALL,
    )
    roles = {(entry["role"], entry.get("content")) for entry in manifest["files"]}
    assert ("chain", None) not in roles and ("cubemap", "chain") not in roles
    assert ("irradiance", None) in roles and ("cubemap", "irradiance") in roles
    assert read_manifest(tmp_path / "out")["files"] == manifest["files"]


def test_a_backend_that_fails_to_close_publishes_nothing(tmp_path, monkeypatch):
    def broken_close(self):
        raise RuntimeError("device lost while closing")

    monkeypatch.setattr(CPUBackend, "close", broken_close)
    with pytest.raises(RuntimeError, match="device lost"):
        satbake.bake(EXAMPLE_PROBE, tmp_path / "out", outputs=("sat", "chain"), **SMALL)
    assert list(tmp_path.iterdir()) == [], "neither OUT nor a staging folder is left"


def test_an_unwritable_out_is_reported_before_a_missing_backend(tmp_path, monkeypatch):
    def unavailable(name):
        raise BackendUnavailable(f"{name}: no device (test)")

    monkeypatch.setattr(backends, "resolve", unavailable)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(OutputError):
        satbake.bake(EXAMPLE_PROBE, blocker / "out", outputs=("chain",), **SMALL)
    with pytest.raises(BackendUnavailable):
        satbake.bake(EXAMPLE_PROBE, tmp_path / "out", outputs=("chain",), **SMALL)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]
