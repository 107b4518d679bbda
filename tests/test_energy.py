"""Resampling real probes into faces conserves energy (foundation requirement: within 0.5%)."""

from __future__ import annotations

import numpy as np
import pytest

import satbake
from tests.helpers.paths import shared_probes

# Measured worst case 1.34e-4 (bpy_world_sunrise at 256-texel faces), rounded up to one
# significant digit.  The error is deterministic (the golden hashes pin every face texel), so only
# a change of the resampling moves it.  The guaranteed bound (tests/source/test_footprint.py:
# AREA_BOUND, 2.7e-3, per texel plus the share of the energy within one rim texel of the horizon,
# 0.5-14% for these probes) is looser than the 0.5% requirement itself, so this pins the measured
# level.
ENERGY_TOLERANCE = 2e-4


@pytest.mark.parametrize("size", [64, 256])
@pytest.mark.parametrize("probe", shared_probes(), ids=lambda p: p.stem)
def test_faces_keep_the_solid_angle_weighted_mean_radiance(probe, size):
    """Sum of face radiance x disc solid angle over both faces / 4 pi == the source's mean.

    Requirement: 0.5% per channel.  Measured: <= 1.4e-4 (the sun of bpy_world_sunrise, 33000
    times the mean, 8 degrees above the horizon, is the hardest case; the others <= 5.2e-5); an
    off-by-half-texel grid or a missing Jacobian weight breaks it by several percent.
    """
    source = satbake.load_probe(probe)
    faces = satbake.to_dual_paraboloid(source, size)
    ratio = faces.mean_radiance() / source.mean_radiance()
    assert np.max(np.abs(ratio - 1)) <= ENERGY_TOLERANCE, ratio
