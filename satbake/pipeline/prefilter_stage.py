"""The bake's prefilter stage: roughness chains, irradiance and SH, computed and written.

:mod:`satbake.prefilter` computes (arrays in, arrays out); this stage hands each result to the
EXR writer on one background thread, so compressing a level overlaps computing the next, and to
the engine stage (:class:`~satbake.pipeline.engine_stage.EngineStage`), which streams the chain's
cube levels into its KTX2 file as they come.  What it returns, :class:`PrefilterResult`, holds
the very arrays the EXRs hold, so no later stage reads a file back.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from satbake.formats.atomic import write_json
from satbake.formats.exr import background_writes, write_exr
from satbake.geometry import cube
from satbake.geometry.cube import CUBE_FACE_NAMES, CUBE_FACES
from satbake.geometry.paraboloid import FACE_NAMES
from satbake.manifest import exr_entries, file_entry
from satbake.pipeline.plan import BakePlan
from satbake.prefilter.chain import IRRADIANCE_SIZE, OUTPUT_PADDING, build_chain, level_cube
from satbake.prefilter.diffuse import Environment, decompose, face_grid, irradiance, sh_json
from satbake.sat.backends import Backend
from satbake.settings import Settings
from satbake.source.faces import Faces, RadianceSource

__all__ = ["OutputLevel", "PrefilterResult", "run_prefilter"]

Parts = list[tuple[str, np.ndarray, dict[str, Any]]]  # EXR parts: (part name, array, attributes)
CUBE_CONVENTION = "GL cube-map addressing (OpenGL 4.6 table 8.19)"
_DP_PARTS = tuple(zip(FACE_NAMES, FACE_NAMES, strict=True))  # (EXR part, face) of each face
_CUBE_PARTS = tuple(zip(CUBE_FACES, CUBE_FACE_NAMES, strict=True))


@dataclass(frozen=True)
class OutputLevel:
    """A chain level (or the irradiance) as the bake wrote it: float32 arrays, exactly what its
    EXRs hold, and their file names.  ``dp``: dual-paraboloid faces ``[2, M, M, 3]`` with
    ``dp_padding``; ``cube``: GL cube faces ``[6, S, S, 3]``; either may be absent."""

    index: int
    roughness: float | None = None
    lobe: str | None = None
    dp: np.ndarray | None = None
    dp_padding: int = 0
    dp_path: str | None = None
    cube: np.ndarray | None = None
    cube_path: str | None = None

    @property
    def path(self) -> str:
        """The file an engine output made from this level names as its source."""
        return str(self.dp_path if self.dp is not None else self.cube_path)


@dataclass
class PrefilterResult:
    """What the stage wrote: manifest ``entries`` in file order, the chain ``levels`` and
    ``irradiance`` for the engine stage, ``timings`` and the manifest's ``prefilter`` section."""

    entries: list[dict[str, Any]] = field(default_factory=list)
    levels: list[OutputLevel] = field(default_factory=list)
    irradiance: OutputLevel | None = None
    timings: dict[str, float] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


class _Writer:
    """The EXRs of the stage, written on the background thread, and their manifest entries."""

    def __init__(
        self,
        folder: Path,
        settings: Settings,
        attributes: dict[str, Any],
        write: Callable[..., None],
    ) -> None:
        self.folder, self.settings, self.attributes = folder, settings, attributes
        self.write_in_background = write
        self.entries: list[dict[str, Any]] = []

    def exr(self, role: str, name: str, data: np.ndarray, fields: dict[str, Any]) -> np.ndarray:
        """Write ``data`` (dual-paraboloid ``[2, ...]`` or cube ``[6, ...]`` faces) as ``name``;
        returns the float32 faces the file holds (``data`` itself when it is float32 and
        contiguous already, as the chain's levels are: no copy of a level)."""
        faces = np.ascontiguousarray(data, dtype=np.float32)
        names = _DP_PARTS if len(faces) == 2 else _CUBE_PARTS
        parts: Parts = [
            (part, faces[f], {**self.attributes, **fields, "face": face})
            for f, (part, face) in enumerate(names)
        ]
        path = self.folder / name
        self.write_in_background(write_exr, path, parts, self.settings.exr_compression)
        self.entries += exr_entries(role, name, parts, **fields)
        return faces


def run_prefilter(
    folder: Path,
    faces: Faces,
    settings: Settings,
    plan: BakePlan,
    backend: Backend,
    attributes: dict[str, Any],
    source: RadianceSource,
    on_cube: Callable[[Callable[..., None], int, np.ndarray], None],
) -> PrefilterResult:
    """The ``chain``, ``irradiance`` and ``sh`` outputs of ``settings`` into ``folder``.

    ``source`` (the probe) makes the cube level 0 footprint averages of the source itself.
    ``on_cube(write_in_background, k, cube)`` is called with every chain level's cube faces as
    soon as they are computed (the engine stage's KTX2 stream).
    """
    result = PrefilterResult()
    with background_writes() as write_in_background:
        writer = _Writer(folder, settings, attributes, write_in_background)
        t0 = time.perf_counter()
        env = decompose(faces, settings.light_threshold, max_lights=plan.max_lights)
        result.timings["decompose"] = time.perf_counter() - t0
        result.summary["lights"] = {
            "count": env.lights.count,
            "cap_luminance": env.cap,
            "threshold": settings.light_threshold,
        }
        outputs, layouts = set(settings.outputs), tuple(settings.chain_layouts)
        if "chain" in outputs:
            t0 = time.perf_counter()
            levels = build_chain(
                env,
                list(plan.levels),
                backend,
                settings.encoding,
                faces_needed="dual-paraboloid" in layouts,
            )
            result.timings["chain"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            result.summary["chain"] = []
            for level, cube_size in zip(levels, plan.cube_sizes, strict=True):
                spec = level.spec
                fields = {
                    "layout": "dual-paraboloid",
                    "lobe": spec.lobe.kind,
                    "roughness": spec.roughness,
                    "level": spec.index,
                    "method": spec.method,
                    "size": spec.size,
                    "padding": level.padding,
                    "convention": "conventions.md 3",
                }
                summary = {k: v for k, v in level.info.items() if k != "timings"}
                result.summary["chain"].append(
                    {"level": spec.index, "roughness": spec.roughness, **summary}
                )
                stem = f"chain_{spec.lobe.kind}_{spec.index:02d}"
                out = OutputLevel(spec.index, spec.roughness, spec.lobe.kind)
                if "dual-paraboloid" in layouts:
                    name = f"{stem}_dp.exr"
                    dp = writer.exr("chain", name, level.faces, fields)
                    out = replace(out, dp=dp, dp_padding=level.padding, dp_path=name)
                if "cube" in layouts:
                    cube_fields = {
                        **fields,
                        "layout": "cube",
                        "size": cube_size,
                        "padding": 0,
                        "convention": CUBE_CONVENTION,
                    }
                    name = f"{stem}_cube.exr"
                    data = level_cube(env, level, cube_size, source)
                    data = writer.exr("chain", name, data, cube_fields)
                    on_cube(write_in_background, spec.index, data)
                    out = replace(out, cube=data, cube_path=name)
                if out.dp is not None or out.cube is not None:  # chain_layouts=(): no files
                    result.levels.append(out)
            result.timings["chain_write"] = time.perf_counter() - t0
        if "irradiance" in outputs:
            t0 = time.perf_counter()
            result.irradiance = _irradiance(writer, env, settings, backend, layouts)
            result.timings["irradiance"] = time.perf_counter() - t0
        if "sh" in outputs:
            write_json(folder / "sh.json", sh_json(env))
            writer.entries.append(file_entry("sh", "sh.json", format="json", lmax=2))
        result.entries = writer.entries
    return result


def _irradiance(
    writer: _Writer,
    env: Environment,
    settings: Settings,
    backend: Backend,
    layouts: tuple[str, ...],
) -> OutputLevel:
    method = settings.diffuse_method
    fields = {"method": method, "units": "E/pi (albedo-1 radiance)"}
    out = OutputLevel(0)
    if "dual-paraboloid" in layouts or not layouts:
        _, _, dirs = face_grid(IRRADIANCE_SIZE, OUTPUT_PADDING)
        data = irradiance(env, dirs, method, backend, settings.encoding)
        dp_fields = {
            **fields,
            "layout": "dual-paraboloid",
            "size": IRRADIANCE_SIZE,
            "padding": OUTPUT_PADDING,
        }
        dp = writer.exr("irradiance", "irradiance_dp.exr", data, dp_fields)
        out = replace(out, dp=dp, dp_padding=OUTPUT_PADDING, dp_path="irradiance_dp.exr")
    if "cube" in layouts:
        size = cube.cube_size(IRRADIANCE_SIZE)
        data = irradiance(env, cube.texel_directions(size), method, backend, settings.encoding)
        cube_fields = {**fields, "layout": "cube", "size": size, "padding": 0}
        faces = writer.exr("irradiance", "irradiance_cube.exr", data, cube_fields)
        out = replace(out, cube=faces, cube_path="irradiance_cube.exr")
    return out
