"""satbake.native: the compiled kernels' loader (CPU check, thread limit) and what a bake imports.

Each stage's kernels are tested against their Python references in that stage's own tests."""

from __future__ import annotations

import numpy as np
import pytest

from satbake import native
from satbake.errors import BackendUnavailable
from satbake.native import build_info


def test_a_cpu_without_the_builds_instruction_set_is_refused(monkeypatch):
    monkeypatch.setattr(build_info, "CPU_FLAGS", (*build_info.CPU_FLAGS, "no_such_cpu_flag"))
    monkeypatch.setattr(build_info, "ISA", "x86-64-v9")
    with pytest.raises(
        BackendUnavailable, match=r"needs a x86-64-v9 CPU \(missing: no_such_cpu_flag\)"
    ):
        native._check_cpu()


def test_this_cpu_runs_the_build():
    native._check_cpu()  # CI's machine is the one the default level is chosen for


def test_the_thread_limit_reaches_every_loaded_stage():
    before = native.get_threads()
    try:
        native.set_threads(1)
        assert all(native.load(stage).get_threads() == 1 for stage in native.STAGES)
        native.set_threads(0)  # at least one
        assert native.get_threads() == 1
        native.set_threads(3)
        assert {native.load(stage).get_threads() for stage in native.STAGES} == {3}
    finally:
        native.set_threads(before)


def test_a_kernel_checks_its_arrays():
    """Outputs are not converted: a float64 array where float32 is due is refused, not copied
    (a copy would be filled and dropped)."""
    texels = native.load("texels")
    with pytest.raises(TypeError):
        texels.rgba32(np.zeros((4, 3), np.float32), np.zeros((4, 4), np.float64))
