"""Shared fixtures: seeded randomness, strict floating point, the shared probes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_PROBES = ROOT.parent / "shared" / "probes"
EXAMPLE_PROBE = ROOT / "examples" / "probes" / "courtyard.exr"


def shared_probes() -> list[Path]:
    """The three CC0 probes beside the checkout (CI lays ../shared beside its clone)."""
    probes = sorted(SHARED_PROBES.glob("*.exr"))
    assert probes, f"no shared probes found in {SHARED_PROBES}"
    return probes


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(autouse=True)
def _strict_floats():
    """inf/NaN from arithmetic are errors, not silent values (HDR data makes them easy)."""
    with np.errstate(all="raise"):
        yield


@pytest.fixture(autouse=True)
def _no_user_backend(monkeypatch):
    """Tests choose backends explicitly; a developer's $SATBAKE_BACKEND must not leak in."""
    if "SATBAKE_BACKEND" in os.environ:
        monkeypatch.delenv("SATBAKE_BACKEND")
