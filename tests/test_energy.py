"""Resampling real probes into faces conserves energy (foundation requirement: within 0.5%)."""

from __future__ import annotations

import numpy as np
import pytest

import satbake
from tests.conftest import shared_probes


@pytest.mark.parametrize("size", [64, 256])
@pytest.mark.parametrize("probe", shared_probes(), ids=lambda p: p.stem)
def test_faces_keep_the_solid_angle_weighted_mean_radiance(probe, size):
    """Sum of face radiance x disc solid angle over both faces / 4 pi == the source's mean.

    Requirement: 0.5% per channel.  Measured: <= 1e-4 (the sun of bpy_world_sunrise, 33000 times
    the mean, is the hardest case); an off-by-half-texel grid or a missing Jacobian weight breaks
    it by several percent.
    """
    source = satbake.load_probe(probe)
    faces = satbake.to_dual_paraboloid(source, size)
    ratio = faces.mean_radiance() / source.mean_radiance()
    assert np.max(np.abs(ratio - 1)) <= 5e-3, ratio
