"""USD stages for ``--scene stage.usd[a|c|z]``: the dome lights to bake and what materials need.

This module only *reads* a stage with Pixar's ``usd-core`` (``pxr``; the optional ``usd``
extra) into :mod:`satbake.pipeline.scene`'s records; the rules that turn materials into chain
levels and irradiance are that module's (:func:`~satbake.pipeline.scene.needs_from_materials`),
and its :class:`~satbake.pipeline.scene.TextureFiles` reads every texture, confined to the root
layer's folder and capped, as for glTF.  ``docs/pipeline.md`` "USD stages" has the rules:

* **Stage**: ``Usd.Stage.Open`` (composition as authored, payloads loaded); ``--variant
  SET=VALUE`` selects VALUE on every prim that has the variant set SET, in the session layer
  (the files are never written), repeated until no new variant set appears.
* **Dome lights**: every ``UsdLux.DomeLight`` and ``DomeLight_1``; ``inputs:texture:file`` as the
  stage's resolver resolved it relative to the layer that authored the opinion;
  ``inputs:texture:format`` -> satbake's projection; the world rotation -> ``rotate`` /
  ``flip_x`` (:func:`dome_orientation`); ``inputs:intensity``, ``inputs:exposure`` and
  ``inputs:color`` are recorded in the manifest, and with ``--apply-light-params`` baked in as
  the probe's ``radiance_scale`` (``color x intensity x 2^exposure``).  Probes that share a
  texture file, projection, rotation and scale bake once.
* **Materials**: ``UsdShade.MaterialBindingAPI.ComputeBoundMaterial`` (direct and collection
  bindings, all-purpose) of every rendered ``UsdGeom.Gprim``; the surface of the ``mtlx`` render
  context when the material has one, else the universal one: ``UsdPreviewSurface``,
  ``ND_standard_surface`` and ``ND_open_pbr_surface``.  Geometry with no material is the
  *unbound default*: roughness [0, 1], metallic [0, 1] (everything is kept).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from satbake.errors import SettingsError
from satbake.pipeline.scene import (
    MaterialUse,
    SceneError,
    SceneNeeds,
    TextureFiles,
    _number,
    needs_from_materials,
    texture_cap,
)

__all__ = [
    "USD_SUFFIXES",
    "DomeProbe",
    "StageAnalysis",
    "analyse_stage",
    "dome_orientation",
    "is_usd",
    "parse_variants",
]

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")

#: ``inputs:texture:format`` -> satbake's projection (``automatic``: satbake's own detection).
FORMATS = {
    "latlong": "equirect",
    "mirroredBall": "mirrorball",
    "angular": "angular",
    "cubeMapVerticalCross": "cross-v",
    "automatic": "auto",
}
#: The material every unbound prim gets: every level and irradiance are kept.
UNBOUND = "unbound geometry"
_ORTHO_TOLERANCE = 1e-4
_CHANNELS = {"r": 0, "g": 1, "b": 2, "a": 3, "out": 0, "outr": 0, "outg": 1, "outb": 2}


def is_usd(path: str | os.PathLike[str]) -> bool:
    return Path(path).suffix.lower() in USD_SUFFIXES


def _pxr() -> Any:
    """The ``pxr`` package, imported here only: usd-core is the optional ``usd`` extra and
    loads about 100 MB of libraries, which no other command needs."""
    try:
        import pxr
        from pxr import Usd  # noqa: F401
    except ImportError as exc:
        raise SettingsError(
            f"--scene with a USD stage needs Pixar's usd-core, which is not installed "
            f"({exc.name}): pip install 'satbake[usd]' (or bash scripts/setup.sh --usd)"
        ) from None
    import pxr

    return pxr


def parse_variants(items: Iterable[str]) -> tuple[tuple[str, str], ...]:
    """``["lighting=night", ...]`` -> ``(("lighting", "night"), ...)``; a bad item: exit 2."""
    pairs = []
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise SettingsError(f"--variant expects SET=VALUE, not {item!r}")
        pairs.append((name.strip(), value.strip()))
    return tuple(pairs)


@dataclass(frozen=True)
class DomeProbe:
    """One probe to bake: a texture file with the projection and rotation its dome lights give."""

    texture: str
    projection: str
    rotate: float
    flip_x: bool
    prims: tuple[str, ...]
    lights: tuple[dict[str, Any], ...] = field(compare=False, default=())
    radiance_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # --apply-light-params

    def settings_changes(self) -> dict[str, Any]:
        return {
            "projection": self.projection,
            "rotate": self.rotate,
            "flip_x": self.flip_x,
            "radiance_scale": self.radiance_scale,
        }


@dataclass(frozen=True)
class StageAnalysis:
    """What a stage asks for: the material needs and the dome lights' probes."""

    stage: str
    needs: SceneNeeds
    probes: tuple[DomeProbe, ...]
    problems: tuple[str, ...] = ()  # dome lights that cannot be baked (missing texture, ...)

    def needs_for(self, probe: DomeProbe) -> SceneNeeds:
        """``needs`` with this probe's dome lights in the manifest's ``scene`` entry."""
        details = dict(self.needs.details or {})
        details["dome_lights"] = list(probe.lights)
        return SceneNeeds(
            self.needs.source,
            self.needs.roughness,
            self.needs.diffuse,
            self.needs.materials,
            self.needs.notes,
            self.needs.diffuse_reason,
            details,
        )

    def summary(self) -> dict[str, Any]:
        info = self.needs.summary()
        info["probes"] = [
            {"texture": p.texture, **p.settings_changes(), "prims": list(p.prims)}
            for p in self.probes
        ]
        info["problems"] = list(self.problems)
        return info


# --- orientation ---------------------------------------------------------------------------------


def _ry(degrees: float) -> Any:
    import numpy as np

    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def dome_orientation(
    world: Any, *, up_axis: str = "Y", pole_z: bool = False, latlong: bool = True
) -> tuple[float, bool] | None:
    """(``rotate`` degrees, ``flip_x``) that put a dome's texture where USD puts it, or None when
    no turn about +Y (with an optional x mirror) does.

    ``world``: the dome's local-to-world 3 x 3 in column-vector form (USD's ``GfMatrix4d`` is
    row-vector: pass its transpose).  The dome's frame is OpenEXR's latlong frame (UsdLux
    ``DomeLight``: top row +Y, image centre +Z, u = 1/4 +X); ``pole_z`` (``DomeLight_1`` with
    ``poleAxis`` Z, or ``scene`` on a Z-up stage) first turns it +90 degrees about X.  A Z-up
    stage is taken to satbake's Y-up frame by (x, y, z) -> (x, z, -y).  satbake's equirect frame
    is OpenEXR's turned 180 degrees about Y (image centre -Z, u = 3/4 +X: docs/conventions.md), so
    a latlong texture needs ``R_y(180)`` more; the other formats' frames are satbake's own
    (docs/probes.md).  satbake places a texel's direction d at ``R_y(rotate) F d`` (``F`` the x
    mirror when ``flip_x``; ``satbake.source.probe.Probe.world_to_source``).
    """
    import numpy as np

    m = np.asarray(world, dtype=np.float64)[:3, :3]
    norms = np.linalg.norm(m, axis=0)
    if not np.all(norms > 1e-12):
        return None
    m = m / norms  # scale does not turn directions
    if not np.allclose(m.T @ m, np.eye(3), atol=_ORTHO_TOLERANCE):
        return None  # sheared
    to_satbake = (
        np.eye(3) if up_axis.upper() != "Z" else np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    )
    pole = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]) if pole_z else np.eye(3)  # R_x(+90)
    a = to_satbake @ m @ pole @ (_ry(180.0) if latlong else np.eye(3))
    flip = bool(np.linalg.det(a) < 0)
    b = a @ np.diag([-1.0, 1.0, 1.0]) if flip else a
    if abs(b[1, 1] - 1.0) > _ORTHO_TOLERANCE or max(abs(b[0, 1]), abs(b[1, 0])) > _ORTHO_TOLERANCE:
        return None
    angle = math.degrees(math.atan2(b[0, 2], b[0, 0]))
    angle = round(angle, 6)
    if angle <= -180.0:
        angle += 360.0
    return (0.0 if angle == 0 else angle), flip


# --- reading the stage ---------------------------------------------------------------------------


def open_stage(path: Path, variants: Sequence[tuple[str, str]] = ()) -> Any:
    """The composed stage, with ``variants`` selected in its session layer."""
    pxr = _pxr()
    from pxr import Tf, Usd

    del pxr
    if not path.is_file():
        raise SceneError(f"{path}: no such stage file")
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        first = " ".join(str(exc).split())[:300]
        raise SceneError(f"{path}: not a readable USD stage: {first}") from None
    if stage is None:
        raise SceneError(f"{path}: not a readable USD stage")
    if variants:
        stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
        found: dict[str, set[str]] = {name: set() for name, _ in variants}
        wanted = dict(variants)
        for _ in range(16):  # a selection can reveal prims with variant sets of their own
            changed = False
            for prim in stage.Traverse():
                sets = prim.GetVariantSets()
                for name in sets.GetNames():
                    if name not in wanted:
                        continue
                    vset = sets.GetVariantSet(name)
                    names = vset.GetVariantNames()
                    found[name].update(names)
                    if wanted[name] in names and vset.GetVariantSelection() != wanted[name]:
                        vset.SetVariantSelection(wanted[name])
                        changed = True
            if not changed:
                break
        for name, value in variants:
            if not found[name]:
                raise SettingsError(f"--variant {name}={value}: no prim of {path} has {name!r}")
            if value not in found[name]:
                raise SettingsError(
                    f"--variant {name}={value}: {name!r} has no variant {value!r} in {path} "
                    f"(it has: {', '.join(sorted(found[name]))})"
                )
    return stage


def analyse_stage(
    path: str | os.PathLike[str],
    *,
    variants: Sequence[tuple[str, str]] = (),
    max_memory: int | None = None,
    apply_light_params: bool = False,
) -> StageAnalysis:
    """Read a USD stage: its dome lights' probes and its materials' needs (the module rules).

    ``apply_light_params``: bake each dome light's ``color x intensity x 2^exposure`` into its
    probe's radiance (UsdLux's emitted radiance), instead of only recording them."""
    path = Path(path)
    stage = open_stage(path, variants)
    from pxr import Usd, UsdGeom

    files = TextureFiles(path.parent, texture_cap(max_memory))
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    notes: list[str] = []
    prims = list(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    probes, problems = _dome_probes(prims, up_axis, notes, apply_light_params)
    materials = _materials(stage, prims, files, notes)
    details = {
        "stage": str(path),
        "up_axis": up_axis,
        "variants": {k: v for k, v in variants},
    }
    needs = needs_from_materials(path.name, materials, notes, details)
    return StageAnalysis(str(path), needs, tuple(probes), tuple(problems))


def _authoring_layer(attr: Any) -> Any:
    """The layer of the strongest opinion of ``attr`` (None when only the fallback applies)."""
    stack = attr.GetPropertyStack()
    return stack[0].layer if stack else None


def _asset(attr: Any) -> tuple[str, str, str]:
    """(authored path, resolved path or "", the layer that authored it) of an asset attribute."""
    value = attr.Get()
    if value is None:
        return "", "", ""
    layer = _authoring_layer(attr)
    where = layer.identifier if layer is not None else ""
    return value.path, value.resolvedPath or "", where


def _dome_probes(
    prims: Sequence[Any], up_axis: str, notes: list[str], apply_light_params: bool = False
) -> tuple[list[DomeProbe], list[str]]:
    from pxr import Sdf, Usd, UsdGeom, UsdLux

    dome_types = [UsdLux.DomeLight] + (
        [UsdLux.DomeLight_1] if hasattr(UsdLux, "DomeLight_1") else []
    )
    groups: dict[tuple[str, str, float, bool, tuple[float, ...]], list[dict[str, Any]]] = {}
    problems: list[str] = []
    for prim in prims:
        schema = next((t for t in dome_types if prim.IsA(t)), None)
        if schema is None:
            continue
        light = schema(prim)
        where = str(prim.GetPath())
        if UsdGeom.Imageable(prim).ComputeVisibility() == UsdGeom.Tokens.invisible:
            notes.append(f"{where}: dome light is invisible; not baked")
            continue
        authored, resolved, layer = _asset(light.GetTextureFileAttr())
        if not authored:
            problems.append(f"{where}: dome light has no inputs:texture:file")
            continue
        if not resolved or not os.path.isfile(resolved):
            anchored = (
                Sdf.ComputeAssetPathRelativeToLayer(Sdf.Layer.Find(layer), authored)
                if layer and Sdf.Layer.Find(layer)
                else authored
            )
            problems.append(
                f"{where}: dome light texture {authored} not found "
                f"(looked for {anchored or authored}, authored in {layer or 'an unknown layer'})"
            )
            continue
        fmt = str(light.GetTextureFormatAttr().Get() or "automatic")
        projection = FORMATS.get(fmt)
        if projection is None:
            problems.append(f"{where}: inputs:texture:format {fmt!r} is not one satbake reads")
            continue
        latlong = projection == "equirect"
        if projection == "auto":
            latlong = _detected_equirect(resolved, where)
        pole_z = False
        if schema is not UsdLux.DomeLight:
            pole = str(prim.GetAttribute("poleAxis").Get() or "scene")
            pole_z = pole == "Z" or (pole == "scene" and up_axis == "Z")
        xform = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
        world = [[xform[j][i] for j in range(3)] for i in range(3)]  # row-vector -> column
        turn = dome_orientation(world, up_axis=up_axis, pole_z=pole_z, latlong=latlong)
        if turn is None:
            problems.append(
                f"{where}: dome light is turned about an axis other than the up axis; satbake "
                "rotates probes about +Y only (--rotate)"
            )
            continue
        rotate, flip = turn
        api = UsdLux.LightAPI(prim)
        colour = api.GetColorAttr().Get()
        record = {
            "prim": where,
            "type": prim.GetTypeName(),
            "texture": authored,
            "resolved": resolved,
            "layer": layer,
            "format": fmt,
            "projection": projection,
            "pole_axis": "Z" if pole_z else "Y",
            "rotate": rotate,
            "flip_x": flip,
            "intensity": float(api.GetIntensityAttr().Get()),
            "exposure": float(api.GetExposureAttr().Get()),
            "color": [float(c) for c in colour] if colour is not None else [1.0, 1.0, 1.0],
            "applied": apply_light_params,  # baked into the radiance, or only recorded
        }
        scale = (1.0, 1.0, 1.0)
        if apply_light_params:  # UsdLux: emitted radiance = color x intensity x 2^exposure
            gain = record["intensity"] * 2.0 ** record["exposure"]
            scale = tuple(c * gain for c in record["color"])
        key = (os.path.realpath(resolved), projection, rotate, flip, scale)
        groups.setdefault(key, []).append(record)
    probes = [
        DomeProbe(
            records[0]["resolved"],
            key[1],
            key[2],
            key[3],
            tuple(r["prim"] for r in records),
            tuple(records),
            (key[4][0], key[4][1], key[4][2]),
        )
        for key, records in groups.items()
    ]
    return probes, problems


def _detected_equirect(file: str, where: str) -> bool:
    from satbake.errors import SatbakeError
    from satbake.source.probe import inspect_probe

    try:
        return inspect_probe(file).get("projection") == "equirect"
    except SatbakeError as exc:
        raise SceneError(f"{where}: dome light texture {file}: {exc}") from None


# --- materials -----------------------------------------------------------------------------------


def _rendered(prim: Any) -> bool:
    from pxr import UsdGeom

    imageable = UsdGeom.Imageable(prim)
    if imageable.ComputeVisibility() == UsdGeom.Tokens.invisible:
        return False
    return imageable.ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)


def _materials(
    stage: Any, prims: Sequence[Any], files: TextureFiles, notes: list[str]
) -> list[MaterialUse]:
    from pxr import UsdGeom, UsdShade

    bound: dict[str, list[str]] = {}
    unbound: list[str] = []
    by_path: dict[str, Any] = {}
    gprims = [p for p in prims if p.IsA(UsdGeom.Gprim)]
    for prim in gprims:
        if not _rendered(prim):
            continue
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        if not material:
            unbound.append(str(prim.GetPath()))
            continue
        key = str(material.GetPath())
        by_path[key] = material
        bound.setdefault(key, []).append(str(prim.GetPath()))
    if not gprims:
        for prim in prims:
            if prim.IsA(UsdShade.Material):
                by_path[str(prim.GetPath())] = UsdShade.Material(prim)
                bound[str(prim.GetPath())] = []
        if bound:
            notes.append("no geometry: every material of the stage counts")
    uses = [_material_use(by_path[key], key, tuple(bound[key]), files) for key in sorted(bound)]
    if unbound:
        uses.insert(
            0,
            MaterialUse(
                None, UNBOUND, len(unbound), ((0.0, 1.0),), (0.0, 1.0), prims=tuple(unbound)
            ),
        )
    return uses


class _Inputs:
    """A surface shader's inputs as value ranges: constants, or the range a texture reads."""

    def __init__(self, shader: Any, label: str, files: TextureFiles, notes: list[str]) -> None:
        self.shader, self.label, self.files, self.notes = shader, label, files, notes

    def authored(self, name: str) -> Any:
        inp = self.shader.GetInput(name)
        if not inp:
            return None
        attrs = inp.GetValueProducingAttributes()
        return attrs[0] if attrs else None

    def constant(self, name: str, default: Any) -> Any:
        attr = self.authored(name)
        if attr is None:
            return default
        from pxr import UsdShade

        if UsdShade.Output.IsOutput(attr):
            return None  # connected: not a constant
        value = attr.Get()
        return default if value is None else value

    def range(self, names: Sequence[str], default: float) -> tuple[float, float]:
        """The [lo, hi] an input takes (the first of ``names`` authored); unknown: [0, 1]."""
        from pxr import UsdShade

        name = next((n for n in names if self.authored(n) is not None), names[0])
        attr = self.authored(name)
        if attr is None:
            return default, default
        if UsdShade.Output.IsOutput(attr):
            return self._texture(name, attr)
        value = attr.Get()
        if value is None:
            return default, default
        x = _number(float(value), default, name, self.label, self.notes)
        return (0.0, 1.0) if x is None else (x, x)

    def _texture(self, name: str, attr: Any) -> tuple[float, float]:
        from pxr import UsdShade

        source = UsdShade.Shader(attr.GetPrim())
        node = str(source.GetShaderId() or "")
        output = UsdShade.Output(attr).GetBaseName()
        channel = _CHANNELS.get(output)
        reads_file = node == "UsdUVTexture" or node.startswith(("ND_image_", "ND_tiledimage_"))
        if not reads_file or channel is None:
            self.notes.append(
                f"{self.label}: {name} comes from {node or source.GetPath()}.{output}, which "
                "satbake does not evaluate; assuming the full range [0, 1]"
            )
            return 0.0, 1.0
        file_input = source.GetInput("file")
        authored, resolved = "", ""
        if file_input:
            authored, resolved, _ = _asset(file_input.GetAttr())
        if not resolved:
            self.notes.append(
                f"{self.label}: {name} texture {authored or '(none)'} not found; assuming its "
                "full range"
            )
            return 0.0, 1.0
        ranges, problem = self.files.file_ranges(resolved, (channel,))
        if ranges is None:
            self.notes.append(f"{self.label}: {name} texture {problem}; assuming its full range")
            return 0.0, 1.0
        lo, hi = ranges[0]
        if node == "UsdUVTexture":  # value = texel * scale + bias, per channel
            scale = _component(source, "scale", channel, 1.0)
            bias = _component(source, "bias", channel, 0.0)
            lo, hi = sorted((lo * scale + bias, hi * scale + bias))
            lo, hi = min(1.0, max(0.0, lo)), min(1.0, max(0.0, hi))
        return round(lo, 6), round(hi, 6)


def _component(shader: Any, name: str, channel: int, default: float) -> float:
    inp = shader.GetInput(name)
    value = inp.Get() if inp else None
    if value is None:
        return default
    try:
        x = float(value[channel])
    except (TypeError, IndexError):
        return default
    return x if math.isfinite(x) else default


def _material_use(
    material: Any, path: str, prims: tuple[str, ...], files: TextureFiles
) -> MaterialUse:
    notes: list[str] = []
    shader, _, _ = material.ComputeSurfaceSource("mtlx")  # mtlx when authored, else universal
    if not shader:
        notes.append(f"{path}: no surface shader; assuming the full range and diffuse")
        return MaterialUse(
            None, path, len(prims), ((0.0, 1.0),), (0.0, 1.0), notes=tuple(notes), prims=prims
        )
    node = str(shader.GetShaderId() or "")
    inputs = _Inputs(shader, path, files, notes)
    if node == "UsdPreviewSurface":
        lobes = [inputs.range(["roughness"], 0.5)]
        coat = inputs.range(["clearcoat"], 0.0)
        if coat[1] > 0.0:
            lobes.append(inputs.range(["clearcoatRoughness"], 0.01))
        if inputs.constant("useSpecularWorkflow", 0) == 1:
            colour = inputs.constant("diffuseColor", (0.18, 0.18, 0.18))
            black = colour is not None and all(float(c) <= 0.0 for c in colour)
            metallic = (1.0, 1.0) if black else (0.0, 0.0)
        else:
            metallic = inputs.range(["metallic"], 0.0)
        if inputs.constant("opacity", 1.0) == 0.0:
            metallic = (1.0, 1.0)  # fully transparent: no diffuse lobe
    elif node.startswith(("ND_standard_surface", "ND_open_pbr_surface")):
        openpbr = node.startswith("ND_open_pbr_surface")
        lobes = [inputs.range(["specular_roughness"], 0.3 if openpbr else 0.2)]
        coat = inputs.range(["coat_weight" if openpbr else "coat"], 0.0)
        if coat[1] > 0.0:
            lobes.append(inputs.range(["coat_roughness"], 0.0 if openpbr else 0.1))
        metallic = inputs.range(["base_metalness", "metalness"], 0.0)
        base = inputs.range(["base_weight", "base"], 1.0)
        if base[1] <= 0.0:
            metallic = (1.0, 1.0)  # no base (diffuse) weight
    else:
        notes.append(
            f"{path}: surface {node or shader.GetPath()} is not one satbake reads "
            "(UsdPreviewSurface, ND_standard_surface, ND_open_pbr_surface); assuming the full "
            "range and diffuse"
        )
        lobes, metallic = [(0.0, 1.0)], (0.0, 1.0)
    rounded = tuple((round(lo, 6), round(hi, 6)) for lo, hi in lobes)
    return MaterialUse(
        None,
        path,
        len(prims),
        rounded,
        (round(metallic[0], 6), round(metallic[1], 6)),
        notes=tuple(notes),
        prims=prims,
    )
