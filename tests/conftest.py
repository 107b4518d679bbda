"""Shared fixtures: seeded randomness, strict floating point, no user backend.

Helpers that tests import (paths, synthetic images and probes, readers) live in
``tests/helpers``; this file only holds fixtures, which pytest hands to tests by name.
"""

from __future__ import annotations

import os

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)  # tests/refs/make_libktx_refs.py uses the same seed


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
