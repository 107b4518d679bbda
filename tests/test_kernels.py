"""The kernel-source loader: locations, strict includes, defines, caching, hash."""

from __future__ import annotations

import re

import pytest

from satbake import _kernels as kernels
from tests.helpers.paths import ROOT

KERNELS = ROOT / "satbake" / "_kernels"  # the real sources, package data beside the loader


@pytest.fixture
def fake_roots(tmp_path, monkeypatch):
    """A private gl/ and cl/ tree that kernels.root() resolves to (the loader's own folder)."""
    package = tmp_path / "satbake" / "_kernels"
    for lang in kernels.LANGS:
        (package / lang / "include").mkdir(parents=True)
    monkeypatch.setattr(kernels, "_PACKAGE_DIR", package)
    kernels.clear_cache()
    yield package
    kernels.clear_cache()


def test_roots_are_the_folders_beside_the_loader(fake_roots, monkeypatch):
    assert kernels.root("gl") == fake_roots / "gl"
    only_cl = fake_roots.parent / "only_cl"
    (only_cl / "cl").mkdir(parents=True)
    monkeypatch.setattr(kernels, "_PACKAGE_DIR", only_cl)
    assert kernels.root("cl") == only_cl / "cl"
    with pytest.raises(kernels.MissingInclude):
        kernels.root("gl")
    with pytest.raises(ValueError):
        kernels.root("metal")


def test_real_roots_are_the_package_folders():
    assert kernels.root("gl") == KERNELS / "gl"
    assert kernels.root("cl") == KERNELS / "cl"


def test_includes_resolve_once_and_defines_follow_version(fake_roots):
    gl = fake_roots / "gl"
    fixture = ROOT / "tests" / "gl" / "loader_fixture"  # GLSL stays in .glsl/.comp files
    for name in ("main.comp", "include/a.glsl", "include/b.glsl"):
        (gl / name).write_text((fixture / name).read_text())
    text = kernels.source("gl", "main.comp", {"N": 3, "F": 0.5, "ON": True, "T": "uint"})
    lines = text.splitlines()
    assert lines[:2] == ["// header", "#version 430"]
    assert lines[2:6] == ["#define F 0.5", "#define N 3", "#define ON 1", "#define T uint"]
    assert text.count("#define B 2.0") == 1
    assert "#include" not in text


CL_FIXTURE = ROOT / "tests" / "cl" / "loader_fixture"  # OpenCL C stays in .cl/.h files


def _put(folder, name, fixture):
    (folder / name).write_text((CL_FIXTURE / fixture).read_text())


def test_missing_include_raises(fake_roots):
    _put(fake_roots / "cl", "k.cl", "missing.cl")
    with pytest.raises(kernels.MissingInclude, match=r"nowhere\.h"):
        kernels.source("cl", "k.cl")
    with pytest.raises(kernels.MissingInclude):
        kernels.source("cl", "absent.cl")


def test_include_cycles_end_and_bad_defines_raise(fake_roots):
    cl = fake_roots / "cl"
    for name in ("x.h", "y.h"):
        _put(cl, name, name)
    _put(cl, "k.cl", "cycle.cl")
    assert kernels.source("cl", "k.cl") == "int y;\nint x;\n"  # each file once
    _put(cl, "ok.cl", "ok.cl")
    with pytest.raises(ValueError):
        kernels.source("cl", "ok.cl", {"not an identifier": 1})
    with pytest.raises(ValueError):
        kernels.source("cl", "ok.cl", {"X": "two\nlines"})


def test_sources_are_cached_and_hash_tracks_edits(fake_roots):
    cl = fake_roots / "cl"
    _put(cl, "k.cl", "v1.cl")
    first, digest = kernels.source("cl", "k.cl"), kernels.sources_hash()
    _put(cl, "k.cl", "v2.cl")
    assert kernels.source("cl", "k.cl") == first  # cached until clear_cache()
    kernels.clear_cache()
    assert kernels.source("cl", "k.cl") != first
    assert kernels.sources_hash() != digest
    assert re.fullmatch(r"[0-9a-f]{64}", digest)


def test_every_kernel_file_opens_with_a_comment():
    """Purpose, bindings, dispatch geometry and precision notes come first in each kernel."""
    files = [*sorted((KERNELS / "gl").glob("*.*")), *sorted((KERNELS / "cl").glob("*.*"))]
    files += sorted((KERNELS / "gl" / "include").glob("sat*.glsl"))
    assert files
    for path in files:
        first = path.read_text().lstrip().splitlines()[0]
        assert first.startswith("//"), f"{path.name} does not open with a comment"


def test_no_kernel_source_in_python_strings():
    for path in (ROOT / "satbake").rglob("*.py"):
        text = path.read_text()
        assert "#version" not in text or path == KERNELS / "__init__.py", path
        assert "__kernel" not in text, path


def test_value_types_match_reference_layouts():
    assert kernels.value_type("paper").nbytes == 4
    assert kernels.value_type("wrap", 64).limbs == 2
    assert kernels.value_type("wrap", 128).nbytes == 16
    with pytest.raises(ValueError):
        kernels.value_type("float64")
