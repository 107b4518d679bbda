"""Every size of a bake, derived once: faces, padding, working faces, chain levels, cube mips.

:func:`plan_bake` is the one place a bake's sizes come from; every stage reads them from the
:class:`BakePlan` it is handed.  The face size rule itself (:func:`satbake.settings.face_layout`)
lives in the numpy-free settings module, so the batch's memory estimate uses the same rule.
"""

from __future__ import annotations

from dataclasses import dataclass

from satbake.geometry.cube import cube_size
from satbake.prefilter.chain import (
    LIGHT_BIN_MIN,
    WORKING_OVERSAMPLE,
    LevelSpec,
    cube_level_size,
    plan_levels,
    roughness_levels,
)
from satbake.prefilter.diffuse import MAX_LIGHTS
from satbake.settings import Settings, face_layout
from satbake.source.faces import WORKING_SPACING, choose_supersample
from satbake.source.probe import Probe

__all__ = ["BakePlan", "plan_bake"]

_CUBE_ONLY_OUTPUTS = frozenset({"chain", "irradiance", "sh"})


@dataclass(frozen=True)
class BakePlan:
    """The sizes of one bake.

    ``face_size`` N, ``padding`` P and ``max_width`` are the bake's faces and tables (the
    manifest's ``face_size``); ``work_size`` is the size the probe is resampled to (N, or smaller
    working faces for a cube-only chain: :func:`_working_face_size`) with ``supersample``
    sub-samples (None: the resampler's choice); ``levels`` are the chain's levels (empty without a
    chain) and ``cube_sizes`` their cube faces (level 0's is ``cube_size(N)``).
    """

    face_size: int
    padding: int
    max_width: int
    work_size: int
    supersample: int | None
    levels: tuple[LevelSpec, ...]
    cube_sizes: tuple[int, ...]

    @property
    def max_lights(self) -> int:
        """At most :data:`~satbake.prefilter.diffuse.MAX_LIGHTS` lights on N-texel faces, scaled
        by the texel count on smaller working faces (they keep covering the same solid angle)."""
        return max(64, round(MAX_LIGHTS * (self.work_size / self.face_size) ** 2))


def plan_bake(probe: Probe, settings: Settings) -> BakePlan:
    """The :class:`BakePlan` of ``settings`` for ``probe``."""
    size, padding, max_width = face_layout(settings, probe.texel_angle)
    levels: tuple[LevelSpec, ...] = ()
    if "chain" in settings.outputs:
        levels = tuple(
            plan_levels(
                settings.lobe,
                roughness_levels(settings.levels, settings.roughness),
                size,
                chain_method=settings.chain_method,
                quality=settings.quality,
            )
        )
    work_size = _working_face_size(settings, size, levels)
    supersample = settings.supersample
    if supersample is None and work_size != size:  # working faces, averaged down again
        supersample = choose_supersample(probe, work_size, WORKING_SPACING)
    base = cube_size(size)
    cube_sizes = tuple(cube_level_size(spec, base) for spec in levels)
    return BakePlan(size, padding, max_width, work_size, supersample, levels, cube_sizes)


def _working_face_size(settings: Settings, base_size: int, levels: tuple[LevelSpec, ...]) -> int:
    """Face size to resample the probe to: ``base_size`` (N) unless nothing reads N-texel faces.

    A bake whose only outputs are cube chains (plus irradiance / SH) reads the probe at N only
    through the cube level 0, which comes from the source itself; every other level works on
    faces of its own N_k.  Its faces are then resampled at ``WORKING_OVERSAMPLE x`` the finest
    filtered level (at least the 128-texel SH projection grid, at most N): the lights are
    extracted, and each level's faces box-downsampled, from those.  The levels' sizes are still
    planned from N.
    """
    if not set(settings.outputs) <= _CUBE_ONLY_OUTPUTS or "chain" not in settings.outputs:
        return base_size
    if "dual-paraboloid" in settings.chain_layouts:
        return base_size
    finest = max((spec.size for spec in levels if spec.method != "face"), default=0)
    size = max(WORKING_OVERSAMPLE * finest, LIGHT_BIN_MIN)
    if size >= base_size or base_size % size:
        return base_size
    return size
