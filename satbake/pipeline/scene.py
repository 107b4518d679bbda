"""Scene analysis: which parts of a bake a scene actually uses (``--scene FILE``).

:func:`analyse_scene` reads a ``.gltf`` / ``.glb`` with pygltflib and returns a
:class:`SceneNeeds`; :meth:`SceneNeeds.apply` narrows a :class:`~satbake.settings.Settings` to
that and lists every thing left out, with the reason, for the manifest's ``skipped``.  A USD
stage is read by :mod:`satbake.pipeline.usd_scene` into the same :class:`MaterialUse` records;
this module keeps the rules for both (:func:`needs_from_materials`, :func:`plan`) and the one
confined, capped texture reader (:class:`TextureFiles`).

Rules (``docs/pipeline.md`` "Skipping what a scene does not need"):

* **Materials considered**: those referenced by a mesh primitive; a primitive without a material
  uses the glTF default material (metallic 1, roughness 1).  A file with no meshes is a material
  library: every material counts.  ``KHR_materials_unlit`` materials need no lighting at all.
* **Roughness used** by a material: ``roughnessFactor`` times the range of the G channel of its
  ``metallicRoughnessTexture`` (read with OpenImageIO), or the factor alone without a texture.
  ``KHR_materials_clearcoat`` adds its clearcoat roughness; ``KHR_materials_pbrSpecularGlossiness``
  gives ``1 - glossiness``.  An unreadable texture counts as its full range ``[0, factor]``.
* **Levels needed**: every chain level inside a used range, plus the level just below and just
  above it (the runtime interpolates between neighbouring levels); a value on a level needs only
  that level.  Levels outside every range are skipped.
* **Diffuse irradiance** (outputs ``irradiance``, ``sh``) is needed when any material is not fully
  metallic: ``metallicFactor`` times the B channel range goes below 1.
* **SAT orders**: each chain level builds only the tables its filter reads: none for roughness 0
  (a copy of the faces), the wide lobes' ``sh`` levels or the brute-forced ones, the orders of
  the lobe's kernel mixture (``satbake.prefilter.lobes``, orders 2 and 3) otherwise; a skipped
  level's tables are not built.
  The ``sat`` output (tables for the engine) is the target's choice and is never narrowed.  The
  manifest's ``scene`` entry lists each kept level with its method and orders.
* **Layouts** (``chain_layouts``) are what the target wants; they are dropped (and listed) only
  when neither a chain nor irradiance is written.
"""

from __future__ import annotations

import base64
import math
import os
import stat
import tempfile
import urllib.parse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from satbake.errors import ExitCode, SatbakeError
from satbake.settings import Settings

__all__ = [
    "DIFFUSE_OUTPUTS",
    "MaterialUse",
    "SceneError",
    "SceneNeeds",
    "TextureFiles",
    "analyse_scene",
    "levels_needed",
    "needs_from_materials",
]

DIFFUSE_OUTPUTS = ("irradiance", "sh")
CHAIN_OUTPUT = "chain"
METAL = 1.0 - 1e-6  # metallic at or above this is a pure metal (8-bit 255 reads as exactly 1.0)
_LEVEL_TOLERANCE = 1e-6
_MIME_SUFFIX = {"image/png": ".png", "image/jpeg": ".jpg", "image/webp": ".webp"}

#: A scene texture may decode (width x height x channels x 4 bytes of float32) to at most this
#: fraction of the memory budget (``Settings.max_memory``; its default without one).  The reader
#: holds the decoded pixels plus a channel mask and copy, under twice that.
TEXTURE_BUDGET_FRACTION = 4


def texture_cap(max_memory: int | None = None) -> int:
    """Bytes a scene texture may take decoded (and encoded): a quarter of the memory budget."""
    budget = Settings.max_memory if max_memory is None or max_memory <= 0 else max_memory
    return max(1, int(budget) // TEXTURE_BUDGET_FRACTION)


class _NotRead(ValueError):
    """A texture satbake refuses to read (outside the scene's folder, not a file, too large)."""


class SceneError(SatbakeError):
    """The scene file cannot be read (bad glTF, missing buffer)."""

    exit_code = ExitCode.BAD_INPUT


@dataclass(frozen=True)
class MaterialUse:
    """What one material asks of the environment lighting."""

    index: int | None  # None: the glTF default material
    name: str
    primitives: int
    roughness: tuple[tuple[float, float], ...]  # perceptual roughness ranges of its lobes
    metallic: tuple[float, float]
    unlit: bool = False
    notes: tuple[str, ...] = ()
    prims: tuple[str, ...] = ()  # USD: the geometry prims bound to it (glTF: none recorded)

    @property
    def diffuse(self) -> bool:
        return not self.unlit and self.metallic[0] < METAL

    @property
    def label(self) -> str:
        return self.name or ("default material" if self.index is None else f"#{self.index}")

    def describe(self) -> str:
        label = self.label
        if self.unlit:
            return f"{label}: unlit"
        ranges = ", ".join(_range_text(r) for r in self.roughness)
        return f"{label}: roughness {ranges}, metallic {_range_text(self.metallic)}"


@dataclass(frozen=True)
class SceneNeeds:
    """What a scene (or an explicit flag) needs; ``None`` fields leave the settings as they are."""

    source: str
    roughness: tuple[tuple[float, float], ...] | None = None
    diffuse: bool | None = None
    materials: tuple[MaterialUse, ...] = ()
    notes: tuple[str, ...] = ()
    diffuse_reason: str = ""
    #: Extra JSON entries of :meth:`summary` (USD: ``stage``, ``variants``, ``dome_lights``).
    details: dict[str, Any] | None = field(default=None, compare=False)

    def combine(self, other: SceneNeeds) -> SceneNeeds:
        """Both constraints: the first roughness constraint given, diffuse only if both need it."""
        roughness = self.roughness if self.roughness is not None else other.roughness
        known = [n for n in (self, other) if n.diffuse is not None]
        diffuse = all(n.diffuse for n in known) if known else None
        reason = next((n.diffuse_reason for n in known if n.diffuse is False), "")
        return SceneNeeds(
            f"{self.source} + {other.source}",
            roughness,
            diffuse,
            self.materials + other.materials,
            self.notes + other.notes,
            reason,
            {**(self.details or {}), **(other.details or {})} or None,
        )

    def summary(self) -> dict[str, Any]:
        """JSON description (for ``--json`` and logs)."""
        return {
            "source": self.source,
            "roughness": None if self.roughness is None else [list(r) for r in self.roughness],
            "diffuse": self.diffuse,
            "materials": [m.describe() for m in self.materials],
            "notes": list(self.notes),
            **(self.details or {}),
        }

    def apply(self, settings: Settings) -> tuple[Settings, list[dict[str, Any]]]:
        """Settings narrowed to what is needed, and the ``skipped`` entries saying why."""
        return plan(settings, self)

    def decision(self, settings: Settings) -> dict[str, Any]:
        """What the narrowed ``settings`` bake (the manifest's ``scene``)."""
        return decision(settings, self)


def _range_text(r: tuple[float, float]) -> str:
    return f"{r[0]:g}" if r[0] == r[1] else f"[{r[0]:g}, {r[1]:g}]"


# --- decisions -----------------------------------------------------------------------------------


def levels_needed(
    levels: Sequence[float], ranges: Iterable[tuple[float, float]]
) -> dict[float, tuple[float, float]]:
    """{level: the used range that needs it}: levels inside a range plus its two neighbours."""
    grid = sorted(levels)
    needed: dict[float, tuple[float, float]] = {}
    if not grid:
        return needed
    for lo, hi in ranges:
        below = [i for i, g in enumerate(grid) if g <= lo + _LEVEL_TOLERANCE]
        above = [i for i, g in enumerate(grid) if g >= hi - _LEVEL_TOLERANCE]
        first = below[-1] if below else 0
        last = above[0] if above else len(grid) - 1
        for level in grid[first : last + 1]:
            needed.setdefault(level, (lo, hi))
    return needed


def chain_levels(settings: Settings) -> tuple[float, ...]:
    """Roughness of each chain level these settings bake (``chain.roughness_levels``)."""
    # Imported here, like every numpy-loading import of this module: the batch's parent process
    # analyses the scene before it spawns its workers and never loads numpy itself.
    from satbake.prefilter.chain import roughness_levels

    return tuple(roughness_levels(settings.levels, settings.roughness))


def chain_orders(settings: Settings, roughness: float) -> tuple[str, tuple[int, ...]]:
    """(method, SAT orders) of the chain level at ``roughness``
    (:func:`satbake.prefilter.chain.plan_levels`).

    ``face`` (roughness 0: a copy of the faces), ``sh`` (wide lobes: SH + lights) and ``brute``
    (rough Phong) read no table;
    a ``sat`` level reads the orders of its lobe's fitted kernel mixture
    (``satbake.prefilter.lobes``).
    """
    from satbake.prefilter.chain import plan_levels  # numpy: see chain_levels
    from satbake.prefilter.lobes import mixture

    spec = plan_levels(settings.lobe, (float(roughness),), settings.face_size or 256)[0]
    if spec.method != "sat":
        return spec.method, ()
    try:
        return spec.method, tuple(mixture(spec.lobe).orders)
    except (ValueError, KeyError):  # no stored fit for this lobe
        return spec.method, ()


def _level_note(settings: Settings, roughness: float) -> str:
    method, orders = chain_orders(settings, roughness)
    if method == "face":
        return "a copy of the faces"
    if not orders:
        return f"{method}: no SAT"
    return f"its order {' and '.join(map(str, orders))} tables are not built"


def plan(settings: Settings, needs: SceneNeeds) -> tuple[Settings, list[dict[str, Any]]]:
    """Narrow ``settings`` to ``needs``; returns (settings, skipped entries ``{what, why, by}``)."""
    skipped: list[dict[str, Any]] = []
    changes: dict[str, Any] = {}
    outputs = list(settings.outputs)
    where = needs.source

    def skip(what: str, why: str) -> None:
        skipped.append({"what": what, "why": why, "by": where})

    if needs.diffuse is False:
        for kind in DIFFUSE_OUTPUTS:
            if kind in outputs:
                outputs.remove(kind)
                skip(kind, needs.diffuse_reason or f"{where}: no material needs diffuse lighting")
    if CHAIN_OUTPUT in outputs and needs.roughness is not None:
        levels = chain_levels(settings)
        needed = levels_needed(levels, needs.roughness)
        kept = tuple(r for r in levels if r in needed)
        used = ", ".join(_range_text(r) for r in needs.roughness) or "none"
        for r in levels:
            if r not in needed:
                skip(
                    f"chain level roughness {r:g}",
                    f"{where}: no material uses roughness near {r:g} (used: {used}; a level is "
                    f"kept when it lies in a used range or next to one); "
                    f"{_level_note(settings, r)}",
                )
        if not kept:
            outputs.remove(CHAIN_OUTPUT)
            skip(CHAIN_OUTPUT, f"{where}: no material has a specular lobe")
        elif kept != levels:
            changes["roughness"] = kept
    layouts = tuple(getattr(settings, "chain_layouts", ()) or ())
    had = {CHAIN_OUTPUT, "irradiance"} & set(settings.outputs)
    if layouts and had and not ({CHAIN_OUTPUT, "irradiance"} & set(outputs)):
        skip("layouts " + ",".join(layouts), "neither a chain nor irradiance is written")
    if tuple(outputs) != tuple(settings.outputs):
        changes["outputs"] = tuple(outputs)
    return (settings.replace(**changes) if changes else settings), skipped


def decision(settings: Settings, needs: SceneNeeds) -> dict[str, Any]:
    """The manifest's ``scene`` entry: what the scene needs and what the narrowed bake reads."""
    info = needs.summary()
    if CHAIN_OUTPUT in settings.outputs:
        levels: list[dict[str, Any]] = []
        read: set[int] = set()
        for r in chain_levels(settings):
            method, orders = chain_orders(settings, r)
            levels.append({"roughness": r, "method": method, "orders": list(orders)})
            read.update(orders)
        info["chain_levels"] = levels
        info["orders_read_by_chain"] = sorted(read)
    info["outputs"] = list(settings.outputs)
    if needs.materials:
        info["requested_by"] = requested_by(settings, needs)
    return info


_PRIMS_LISTED = 20  # prims named per material in ``requested_by``; the rest are counted


def _who(material: MaterialUse) -> list[str]:
    label = material.label
    if not material.prims:
        return [label]
    named = [f"{label} ({p})" for p in material.prims[:_PRIMS_LISTED]]
    more = len(material.prims) - _PRIMS_LISTED
    return named + ([f"{label} (and {more} more prims)"] if more > 0 else [])


def requested_by(settings: Settings, needs: SceneNeeds) -> dict[str, list[str]]:
    """{output: the materials (and, for USD, the prims bound to them) that ask for it}: each
    kept chain level by the materials whose roughness range keeps it, ``irradiance`` / ``sh`` by
    the materials with a diffuse lobe."""
    asked: dict[str, list[str]] = {}
    lit = [m for m in needs.materials if not m.unlit]
    if CHAIN_OUTPUT in settings.outputs:
        levels = chain_levels(settings)
        for material in lit:
            for level in levels_needed(levels, material.roughness):
                asked.setdefault(f"chain level roughness {level:g}", []).extend(_who(material))
    for kind in DIFFUSE_OUTPUTS:
        if kind in settings.outputs:
            asked[kind] = [who for m in lit if m.diffuse for who in _who(m)]
    return asked


def explicit_needs(*, no_diffuse: bool = False) -> SceneNeeds | None:
    """Needs from command-line flags alone (``--no-diffuse``)."""
    if not no_diffuse:
        return None
    return SceneNeeds("--no-diffuse", diffuse=False, diffuse_reason="--no-diffuse was given")


# --- reading glTF --------------------------------------------------------------------------------


def analyse_scene(path: str | os.PathLike[str], *, max_memory: int | None = None) -> SceneNeeds:
    """Read a ``.gltf`` or ``.glb`` and decide what its materials need (see the module rules).

    Texture files are read only inside the scene file's folder (symlinks resolved), only regular
    files, opened non-blocking, and only up to :func:`texture_cap` of ``max_memory`` decoded; a
    texture refused gets a note and its material the full range.
    """
    import pygltflib  # only a --scene bake needs it

    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such scene file")
    try:
        gltf = pygltflib.GLTF2().load(str(path))
    except Exception as exc:  # pygltflib raises bare exceptions of many kinds on bad files
        raise SceneError(f"{path}: not a readable glTF/GLB file: {exc}") from None
    if gltf is None:
        raise SceneError(f"{path}: not a readable glTF/GLB file")
    reader = _ImageReader(gltf, path, texture_cap(max_memory))
    uses: dict[int | None, int] = {}
    for mesh in gltf.meshes or []:
        for primitive in mesh.primitives or []:
            uses[primitive.material] = uses.get(primitive.material, 0) + 1
    notes: list[str] = []
    if not gltf.meshes:
        uses = dict.fromkeys(range(len(gltf.materials or [])), 0)
        if uses:
            notes.append("no meshes: every material of the file counts")
    materials = []
    for index, count in sorted(uses.items(), key=lambda kv: -1 if kv[0] is None else kv[0]):
        if index is not None and not 0 <= index < len(gltf.materials or []):
            raise SceneError(f"{path}: a primitive uses material {index}, which does not exist")
        material = None if index is None else gltf.materials[index]
        try:
            materials.append(_material_use(material, index, count, reader))
        except _Malformed as exc:
            label = getattr(material, "name", "") or f"material {index}"
            raise SceneError(f"{path}: {label}: malformed: {exc}") from None
    return needs_from_materials(path.name, materials, notes)


def needs_from_materials(
    source: str,
    materials: Sequence[MaterialUse],
    notes: Sequence[str] = (),
    details: dict[str, Any] | None = None,
) -> SceneNeeds:
    """The one decision of every scene format: the roughness ranges of the lit materials, and
    diffuse lighting when any lit material is not fully metallic (the module rules)."""
    lit = [m for m in materials if not m.unlit]
    ranges = tuple(sorted({r for m in lit for r in m.roughness}))
    diffuse_users = [m for m in lit if m.diffuse]
    if diffuse_users:
        reason = ""
    elif lit:
        reason = f"{source}: every material is fully metallic (metallic = 1)"
    else:
        reason = f"{source}: no lit material"
    return SceneNeeds(
        source=source,
        roughness=ranges,
        diffuse=bool(diffuse_users),
        materials=tuple(materials),
        notes=tuple(notes) + tuple(n for m in materials for n in m.notes),
        diffuse_reason=reason,
        details=details,
    )


def _clamp01(x: float) -> float:
    return min(1.0, max(0.0, float(x)))


class _Malformed(ValueError):
    """A material parameter of the wrong JSON type (:func:`analyse_scene` names the scene)."""


def _extension(extensions: Any, name: str) -> dict[str, Any] | None:
    """The ``name`` extension object of a material, None when absent; not an object: malformed."""
    value = extensions.get(name)
    if value is not None and not isinstance(value, dict):
        raise _Malformed(f"{name} must be a JSON object, not {value!r}")
    return value


def _number(value: Any, default: float, what: str, label: str, notes: list[str]) -> float | None:
    """A material factor in [0, 1]: ``default`` when absent, None when NaN or infinite (unknown:
    the caller assumes the safe full range), clamped when outside [0, 1]; both with a note."""
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Malformed(f"{what} must be a number, not {value!r}")
    x = float(value)
    if not math.isfinite(x):
        notes.append(f"{label}: {what} is {x}; unknown, assuming the full range [0, 1]")
        return None
    if not 0.0 <= x <= 1.0:
        notes.append(f"{label}: {what} {x:g} is outside [0, 1]; clamped to {_clamp01(x):g}")
        return _clamp01(x)
    return x


def _scaled(factor: float | None, texture: tuple[float, float]) -> tuple[float, float]:
    """``factor`` times a texture's range; the full range [0, 1] when the factor is unknown."""
    return (0.0, 1.0) if factor is None else (factor * texture[0], factor * texture[1])


def _material_use(
    material: Any, index: int | None, count: int, reader: _ImageReader
) -> MaterialUse:
    """What one material needs.  Raises :class:`_Malformed` for a value of the wrong JSON type;
    NaN / infinite factors are unknown (the full range) and out-of-range ones clamped, with a
    note naming the material."""
    if material is None:
        return MaterialUse(None, "", count, ((1.0, 1.0),), (1.0, 1.0))
    name = material.name or ""
    label = name or f"material {index}"
    extensions = material.extensions or {}
    if not isinstance(extensions, dict):
        raise _Malformed(f"extensions must be a JSON object, not {extensions!r}")
    for key in extensions:
        if str(key).startswith("KHR_materials_"):
            _extension(extensions, key)
    if "KHR_materials_unlit" in extensions:
        return MaterialUse(index, name, count, (), (1.0, 1.0), unlit=True)
    notes: list[str] = []
    sg = _extension(extensions, "KHR_materials_pbrSpecularGlossiness")
    if sg is not None:
        what = "KHR_materials_pbrSpecularGlossiness."
        gloss = _number(sg.get("glossinessFactor"), 1.0, what + "glossinessFactor", label, notes)
        lo = 0.0 if gloss is None else 1.0 - gloss
        rough = (lo, 1.0) if sg.get("specularGlossinessTexture") or gloss is None else (lo, lo)
        colour = sg.get("diffuseFactor", [1, 1, 1, 1])
        if not isinstance(colour, list) or len(colour) < 3:
            raise _Malformed(f"{what}diffuseFactor must be a list of 4 numbers, not {colour!r}")
        channels = [_number(c, 1.0, what + "diffuseFactor", label, notes) for c in colour[:3]]
        diffuse = any(c is None or c > 0 for c in channels)
        metallic = (0.0, 0.0) if diffuse else (1.0, 1.0)
        return MaterialUse(index, name, count, (rough,), metallic, notes=tuple(notes))
    pbr = material.pbrMetallicRoughness
    roughness_factor = _number(
        None if pbr is None else pbr.roughnessFactor, 1.0, "roughnessFactor", label, notes
    )
    metallic_factor = _number(
        None if pbr is None else pbr.metallicFactor, 1.0, "metallicFactor", label, notes
    )
    g_range, b_range = (1.0, 1.0), (1.0, 1.0)
    texture = None if pbr is None else pbr.metallicRoughnessTexture
    if texture is not None:
        ranges, problem = reader.channel_ranges(texture.index, (1, 2))
        if ranges is None:
            notes.append(f"{label}: {problem}; assuming its full range")
            g_range, b_range = (0.0, 1.0), (0.0, 1.0)
        else:
            g_range, b_range = ranges
    lobes = [_scaled(roughness_factor, g_range)]
    clearcoat = _extension(extensions, "KHR_materials_clearcoat")
    if clearcoat:
        what = "KHR_materials_clearcoat."
        coat = _number(
            clearcoat.get("clearcoatFactor"), 0.0, what + "clearcoatFactor", label, notes
        )
        if coat is None or coat > 0.0:
            factor = _number(
                clearcoat.get("clearcoatRoughnessFactor"),
                0.0,
                what + "clearcoatRoughnessFactor",
                label,
                notes,
            )
            textured = clearcoat.get("clearcoatRoughnessTexture")
            lobes.append(_scaled(factor, (0.0, 1.0) if textured else (1.0, 1.0)))
    metallic = _scaled(metallic_factor, b_range)
    rounded = tuple((round(lo, 6), round(hi, 6)) for lo, hi in lobes)
    return MaterialUse(
        index,
        name,
        count,
        rounded,
        (round(metallic[0], 6), round(metallic[1], 6)),
        notes=tuple(notes),
    )


class TextureFiles:
    """Texture files of a scene, read only inside ``folder`` (symlinks resolved), only regular
    files, opened non-blocking, and only within ``cap`` bytes encoded and decoded (the module
    rules; ``docs/pipeline.md``).  The glTF reader and :mod:`satbake.pipeline.usd_scene` share it.
    """

    def __init__(self, folder: Path, cap: int | None = None) -> None:
        self.folder = folder
        self.root = folder.resolve()
        self.cap = texture_cap() if cap is None else cap
        self._ranges: dict[tuple[str, tuple[int, ...]], Any] = {}

    def file_ranges(
        self, file: str | os.PathLike[str], channels: tuple[int, ...]
    ) -> tuple[list[tuple[float, float]] | None, str]:
        """([(min, max)] per channel of the file, "") or (None, why it was not read)."""
        key = (os.fspath(file), channels)
        if key not in self._ranges:
            try:
                data = self.file_bytes(os.fspath(file))
            except _NotRead as exc:
                self._ranges[key] = (None, f"{file} not read: {exc}")
            except (OSError, ValueError) as exc:
                self._ranges[key] = (None, f"{file} unreadable ({exc})")
            else:
                ranges, problem = _pixel_ranges(data, Path(file).suffix, channels, self.cap)
                self._ranges[key] = (ranges, f"{file} {problem}" if problem else "")
        result: tuple[list[tuple[float, float]] | None, str] = self._ranges[key]
        return result

    def file_bytes(self, uri: str) -> bytes:
        """A file URI's bytes (relative to ``folder``, or absolute): inside the folder, a regular
        file, within the cap."""
        target = (self.folder / urllib.parse.unquote(uri)).resolve()
        if not target.is_relative_to(self.root):
            raise _NotRead(f"outside the scene's folder {self.root} (resolves to {target})")
        _regular(os.stat(target).st_mode)
        flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0)
        fd = os.open(target, flags | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as handle:
            info = os.fstat(handle.fileno())
            _regular(info.st_mode)
            if info.st_size > self.cap:
                raise _NotRead(
                    f"file of {_size(info.st_size)} is over the texture cap "
                    f"{_size(self.cap)} (max_memory / {TEXTURE_BUDGET_FRACTION})"
                )
            data = handle.read(self.cap + 1)
        if len(data) > self.cap:
            raise _NotRead(f"file is over the texture cap {_size(self.cap)}")
        return data


class _ImageReader:
    """Texture bytes of a glTF (file URI, data URI or buffer view), read with OpenImageIO."""

    def __init__(self, gltf: Any, path: Path, cap: int | None = None) -> None:
        self.gltf = gltf
        self.files = TextureFiles(path.parent, cap)
        self.folder = self.files.folder
        self.root = self.files.root
        self.cap = self.files.cap
        self._cache: dict[tuple[int, tuple[int, ...]], Any] = {}

    def channel_ranges(
        self, texture_index: int | None, channels: tuple[int, ...]
    ) -> tuple[list[tuple[float, float]] | None, str]:
        """([(min, max)] per channel, "") or (None, why it could not be read)."""
        key = (-1 if texture_index is None else texture_index, channels)
        if key not in self._cache:
            self._cache[key] = self._read(texture_index, channels)
        result: tuple[list[tuple[float, float]] | None, str] = self._cache[key]
        return result

    def _read(
        self, texture_index: int | None, channels: tuple[int, ...]
    ) -> tuple[list[tuple[float, float]] | None, str]:
        textures = self.gltf.textures or []
        if texture_index is None or not 0 <= texture_index < len(textures):
            return None, f"texture {texture_index} does not exist"
        source = textures[texture_index].source
        if source is None or not 0 <= source < len(self.gltf.images or []):
            return None, f"texture {texture_index} has no image source this reader knows"
        image = self.gltf.images[source]
        label = f"image {source}"
        if image.uri and not image.uri.startswith("data:"):
            label += f" ({image.uri})"
        try:
            data, suffix = self._image_bytes(image)
        except _NotRead as exc:
            return None, f"{label} not read: {exc}"
        except (OSError, ValueError, IndexError) as exc:
            return None, f"{label} unreadable ({exc})"
        ranges, problem = _pixel_ranges(data, suffix, channels, self.cap)
        return ranges, (f"{label} {problem}" if problem.startswith("not read") else problem)

    def _image_bytes(self, image: Any) -> tuple[bytes, str]:
        suffix = _MIME_SUFFIX.get(image.mimeType or "", "")
        if image.uri:
            if image.uri.startswith("data:"):
                header, _, payload = image.uri.partition(",")
                mime = header[5:].split(";")[0]
                return self._data_uri(payload), _MIME_SUFFIX.get(mime, suffix)
            file = Path(urllib.parse.unquote(image.uri))
            return self._file_bytes(image.uri), file.suffix or suffix
        if image.bufferView is None:
            raise ValueError("neither uri nor bufferView")
        view = self.gltf.bufferViews[image.bufferView]
        blob = self._buffer(view.buffer)
        start = view.byteOffset or 0
        return blob[start : start + view.byteLength], suffix

    def _buffer(self, index: int) -> bytes:
        buffer = self.gltf.buffers[index]
        if buffer.uri is None:
            blob = self.gltf.binary_blob()
            if blob is None:
                raise ValueError(f"buffer {index} has no data")
            return bytes(blob)
        if buffer.uri.startswith("data:"):
            return self._data_uri(buffer.uri.partition(",")[2])
        return self._file_bytes(buffer.uri)

    def _data_uri(self, payload: str) -> bytes:
        """A base64 payload, decoded only when its size is within the cap."""
        if len(payload) // 4 * 3 > self.cap:
            raise _NotRead(
                f"data URI of {_size(len(payload) // 4 * 3)} is over the texture cap "
                f"{_size(self.cap)} (max_memory / {TEXTURE_BUDGET_FRACTION})"
            )
        return base64.b64decode(payload)

    def _file_bytes(self, uri: str) -> bytes:
        """A file URI's bytes: inside the scene's folder, a regular file, within the cap."""
        return self.files.file_bytes(uri)


def _regular(mode: int) -> None:
    if not stat.S_ISREG(mode):
        kind = (
            "a FIFO"
            if stat.S_ISFIFO(mode)
            else "a directory"
            if stat.S_ISDIR(mode)
            else "a device"
            if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a socket"
            if stat.S_ISSOCK(mode)
            else "not a plain file"
        )
        raise _NotRead(f"not a regular file ({kind})")


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def _pixel_ranges(
    data: bytes, suffix: str, channels: tuple[int, ...], cap: int | None = None
) -> tuple[list[tuple[float, float]] | None, str]:
    """Value range of each channel of an encoded image (normalised to [0, 1] for integer files).

    The header is read first: an image whose float32 pixels (width x height x depth x channels x
    4 bytes) exceed ``cap`` is not decoded.
    """
    cap = texture_cap() if cap is None else cap
    import numpy as np  # see chain_levels
    import OpenImageIO as oiio

    with tempfile.NamedTemporaryFile(suffix=suffix or ".png") as handle:
        handle.write(data)
        handle.flush()
        inp = oiio.ImageInput.open(handle.name)
        if inp is None:
            return None, f"not a readable image ({' '.join(oiio.geterror().split())})"
        try:
            spec = inp.spec()
            width, height, depth, count = spec.width, spec.height, spec.depth, spec.nchannels
            need = width * height * max(1, depth) * count * 4
            if width <= 0 or height <= 0 or count <= 0:
                return None, f"not read: header declares {width}x{height}x{count}"
            if need > cap:
                return None, (
                    f"not read: {width}x{height}x{count} decodes to {_size(need)} of float32, "
                    f"over the texture cap {_size(cap)} (max_memory / {TEXTURE_BUDGET_FRACTION})"
                )
            pixels = inp.read_image(oiio.FLOAT)
        finally:
            inp.close()
    if pixels is None:
        return None, "image read failed"
    array = np.asarray(pixels, dtype=np.float32).reshape(-1, width, count)
    ranges = []
    for c in channels:
        values = array[..., min(c, spec.nchannels - 1)]
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            return None, "no finite texel values"
        lo, hi = float(finite.min()), float(finite.max())
        ranges.append((_clamp01(lo), _clamp01(hi)) if math.isfinite(lo + hi) else (0.0, 1.0))
    return ranges, ""
