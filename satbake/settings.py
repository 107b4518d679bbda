"""One frozen Settings object for everything that changes a bake's output.

The API (``satbake.bake(..., **settings)``), the CLI flags and the daemon all build a
:class:`Settings`; :meth:`Settings.key` hashes the fields that change output bytes, so the same
probe + settings always lands in the same cache entry.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from satbake.errors import SettingsError

# The choices of every setting are owned here, the foundation layer: the modules that implement
# them import these tuples (none keeps a copy), and building the command line (the batch parent,
# before it spawns its workers) imports neither numpy nor the compiled kernels.
ENCODINGS = ("float64", "paper", "wrap")  # SAT encodings (satbake.sat.tables)
ORDERS = (1, 2, 3)  # SAT orders (satbake.sat.tables)
PROJECTIONS = (  # what satbake.source.probe reads
    "equirect",
    "cross-h",
    "cross-v",
    "strip-h",
    "strip-v",
    "faces",
    "angular",
    "mirrorball",
)
BACKEND_NAMES = ("auto", "gl", "cl", "cpu")  # satbake.sat.backends: "auto" and its REGISTRY


def padding_for(order: int, max_width: int) -> int:
    """Padding P so that every centred order-n kernel of width <= max_width at a face texel reads
    inside the face: its lowest read at texel i is ``i - n (w + 1) / 2`` (rounded down), so
    ``P >= n (w_max + 1) / 2 + 1`` (conventions.md section 3) keeps every read at index >= 1."""
    return -(-order * (max_width + 1) // 2) + 1


def auto_face_size(texel_angle: float) -> int:
    """Largest power of two <= 4 / texel_angle, clamped to [64, 2048].

    A face texel spans 4 / N radians at the face centre (its widest), so this gives about one face
    texel per source texel there: 512 for a 1024 x 512 equirect (texel 2 pi / 1024).
    """
    target = 4.0 / max(texel_angle, 1e-9)
    return int(min(2048, max(64, 2 ** math.floor(math.log2(target)))))


def face_layout(settings: Settings, texel_angle: float) -> tuple[int, int, int]:
    """(face size N, padding P, max kernel width) of a bake of a probe whose texels are
    ``texel_angle`` radians across: the one rule, used by the bake and by the batch's memory
    estimate (which knows the probe only from its header)."""
    size = settings.face_size or auto_face_size(texel_angle)
    max_width = settings.max_width or max(1, size // 8)
    padding = settings.padding
    if padding is None and not {"sat", "faces"} & set(settings.outputs):
        padding = 1  # nothing reads the faces' pad but the 1-texel ring of the r = 0 level
    if padding is None:
        padding = padding_for(max(settings.orders), max_width)
    return size, padding, max_width


OUTPUT_KINDS = ("faces", "sat", "chain", "irradiance", "sh", "shader", "brdf_lut", "preview")
CUBE_MAP_FORMATS = ("ktx2", "dds")  # cube map containers (satbake.formats.cube_maps)
OUTPUT_FORMATS = ("exr", *CUBE_MAP_FORMATS)  # of cube chains / irradiance (EXR always written)
PIXEL_TYPES = ("half", "float")  # KTX2 / DDS texels (satbake.formats.cube_texels)
# satbake.runtime.shader (hlsl / msl are translated by glslang + spirv-cross)
SHADER_LANGUAGES = ("glsl", "hlsl", "msl")
BRDF_LUT_VARIANTS = ("gltf", "multiscatter")  # satbake.prefilter.brdf_lut
PREVIEW_FORMATS = ("hdr", "exr")  # lat-long previews (satbake.formats.previews)
CHAIN_LOBES = ("ggx", "phong")  # prefiltering lobes of the chains (docs/chains.md)
CHAIN_LAYOUTS = ("dual-paraboloid", "cube")  # satbake.prefilter.chain
DIFFUSE_METHODS = ("brute", "sh9+lights", "sh9", "paper")  # satbake.prefilter.diffuse.irradiance
CHAIN_METHODS = ("auto", "paper")  # the chain_method setting (satbake.prefilter.chain.plan_levels)
QUALITIES = ("default", "draft")  # satbake.prefilter.chain.QUALITY_TEXELS: texels per lobe median
EXR_COMPRESSIONS = ("none", "zip", "zips", "piz", "rle", "b44", "dwaa", "dwab", "pxr24", "zstd")


@dataclass(frozen=True)
class Settings:
    """Bake settings.  Sizes in texels; angles in degrees; memory in bytes.

    ``face_size`` None picks the largest power of two <= 2 W / pi of an equirect source (about one
    face texel per source texel at the face centre), clamped to [64, 2048].  ``max_width`` is the
    widest SAT kernel the outputs support (default N / 8); it sets the padding
    ``P = n (max_width + 1) / 2 + 1`` for the highest order written.
    """

    # Probe reading (satbake.source.probe.load_probe)
    projection: str = "auto"
    layer: str | None = None
    rotate: float = 0.0
    flip_x: bool = False
    input_colorspace: str | None = None
    working_space: str = "Linear Rec.709 (sRGB)"
    ocio_config: str = "ocio://default"
    allow_ldr: bool = False
    sanitize: bool = False
    keep_negative: bool = False
    radiance_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # after colour conversion
    max_memory: int = 4 << 30
    # Faces
    face_size: int | None = None
    padding: int | None = None
    supersample: int | None = None
    # Tables
    orders: tuple[int, ...] = (1, 2)
    encoding: str = "wrap"
    max_width: int | None = None
    backend: str = "auto"
    # Chains and diffuse (satbake.prefilter.chain / satbake.prefilter.diffuse, docs/chains.md):
    # roughness levels k / (levels - 1) unless ``roughness`` lists them; lights brighter than
    # light_threshold x the mean luminance are integrated exactly.
    lobe: str = "ggx"
    levels: int = 6
    roughness: tuple[float, ...] | None = None
    chain_layouts: tuple[str, ...] = CHAIN_LAYOUTS
    chain_method: str = "auto"
    quality: str = "default"
    diffuse_method: str = "brute"
    light_threshold: float = 8.0
    # Outputs
    outputs: tuple[str, ...] = OUTPUT_KINDS
    # Engine outputs (satbake.runtime.spec, satbake.runtime.shader; docs/outputs.md,
    # docs/runtime-shader.md)
    formats: tuple[str, ...] = OUTPUT_FORMATS
    pixel_type: str = "half"
    shader_languages: tuple[str, ...] = ("glsl",)
    brdf_lut: str = "gltf"
    brdf_lut_size: int = 128
    brdf_lut_samples: int = 4096
    preview_format: str = "hdr"
    exr_compression: str = "zip"

    def __post_init__(self) -> None:
        if not self.orders or any(o not in ORDERS for o in self.orders):
            raise SettingsError(f"orders must be a non-empty subset of {ORDERS}, not {self.orders}")
        object.__setattr__(self, "orders", tuple(sorted(set(self.orders))))
        if self.encoding not in ENCODINGS:
            raise SettingsError(
                f"encoding must be one of {', '.join(ENCODINGS)}, not {self.encoding!r}"
            )
        if self.face_size is not None and not 4 <= self.face_size <= 16384:
            raise SettingsError(f"face_size must be in [4, 16384], not {self.face_size}")
        if self.max_width is not None and self.max_width < 1:
            raise SettingsError(f"max_width must be >= 1, not {self.max_width}")
        self._check_reading()
        self._check_chain()
        unknown = set(self.outputs) - set(OUTPUT_KINDS)
        if unknown:
            raise SettingsError(f"unknown outputs {sorted(unknown)}; expected {OUTPUT_KINDS}")
        self._check_engine()
        if self.exr_compression not in EXR_COMPRESSIONS:
            raise SettingsError(
                f"exr_compression must be one of {', '.join(EXR_COMPRESSIONS)}, "
                f"not {self.exr_compression!r}"
            )

    def _check_reading(self) -> None:
        """Reading and face settings, checked here so a bad value is a usage error (exit 2)
        before any probe is read, not a failure of every bake."""
        for name, low, high in (("padding", 0, 16384), ("supersample", 1, 64)):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not low <= value <= high):
                raise SettingsError(f"{name} must be in [{low}, {high}], not {value}")
        if isinstance(self.max_memory, bool) or not self.max_memory > 0:
            raise SettingsError(
                f"max_memory must be a positive size like 4G, not {self.max_memory}"
            )
        ocio = self.ocio_config
        if "://" not in ocio and not os.path.isfile(ocio):
            what = "a folder, not a config file" if os.path.isdir(ocio) else "no such file"
            raise SettingsError(f"ocio_config {ocio}: {what}")

    def _check_chain(self) -> None:
        if self.lobe not in CHAIN_LOBES:
            raise SettingsError(f"lobe must be one of {', '.join(CHAIN_LOBES)}, not {self.lobe!r}")
        if not 1 <= self.levels <= 64:
            raise SettingsError(f"levels must be in [1, 64], not {self.levels}")
        if self.roughness is not None:
            values = tuple(float(r) for r in self.roughness)
            if not values or any(not 0.0 <= r <= 1.0 for r in values):
                raise SettingsError(f"roughness values must lie in [0, 1], not {self.roughness}")
            object.__setattr__(self, "roughness", values)
        unknown = set(self.chain_layouts) - set(CHAIN_LAYOUTS)
        if unknown:
            raise SettingsError(
                f"unknown chain layouts {sorted(unknown)}; expected {CHAIN_LAYOUTS}"
            )
        object.__setattr__(self, "chain_layouts", tuple(self.chain_layouts))
        if self.quality not in QUALITIES:
            raise SettingsError(
                f"quality must be one of {', '.join(QUALITIES)}, not {self.quality!r}"
            )
        if self.chain_method not in CHAIN_METHODS:
            raise SettingsError(
                f"chain_method must be one of {', '.join(CHAIN_METHODS)}, not {self.chain_method!r}"
            )
        if self.diffuse_method not in DIFFUSE_METHODS:
            raise SettingsError(
                f"diffuse_method must be one of {', '.join(DIFFUSE_METHODS)}, "
                f"not {self.diffuse_method!r}"
            )
        scale = tuple(float(s) for s in self.radiance_scale)
        if len(scale) != 3 or not all(math.isfinite(s) and s >= 0.0 for s in scale):
            raise SettingsError(
                f"radiance_scale must be three finite numbers >= 0 (R, G, B), not {scale}"
            )
        object.__setattr__(self, "radiance_scale", scale)
        if not self.light_threshold > 0.0:
            raise SettingsError(f"light_threshold must be > 0, not {self.light_threshold}")

    def _check_engine(self) -> None:
        for name, values, allowed in (
            ("formats", self.formats, OUTPUT_FORMATS),
            ("shader_languages", self.shader_languages, SHADER_LANGUAGES),
        ):
            unknown = set(values) - set(allowed)
            if unknown:
                raise SettingsError(f"unknown {name} {sorted(unknown)}; expected {allowed}")
        # EXR is always written (satbake verify and the runtime shader read it)
        object.__setattr__(
            self, "formats", tuple(f for f in OUTPUT_FORMATS if f in {"exr", *self.formats})
        )
        object.__setattr__(self, "shader_languages", tuple(dict.fromkeys(self.shader_languages)))
        choices: tuple[tuple[str, str, tuple[str, ...]], ...] = (
            ("pixel_type", self.pixel_type, PIXEL_TYPES),
            ("brdf_lut", self.brdf_lut, BRDF_LUT_VARIANTS),
            ("preview_format", self.preview_format, PREVIEW_FORMATS),
        )
        for name, value, options in choices:
            if value not in options:
                raise SettingsError(f"{name} must be one of {', '.join(options)}, not {value!r}")
        if not 1 <= self.brdf_lut_size <= 4096 or not 1 <= self.brdf_lut_samples <= 1 << 20:
            raise SettingsError(
                f"brdf_lut_size must be in [1, 4096] and brdf_lut_samples in [1, 2^20], not "
                f"{self.brdf_lut_size} and {self.brdf_lut_samples}"
            )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> Settings:
        """Settings from a dict (API keywords, TOML tables); unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise SettingsError(f"unknown setting(s) {', '.join(unknown)}")
        converted = dict(values)
        for key in ("orders", "outputs", "formats", "shader_languages"):
            if key in converted and not isinstance(converted[key], tuple):
                value = converted[key]
                converted[key] = tuple(value.split(",") if isinstance(value, str) else value)
        if "orders" in converted:
            converted["orders"] = tuple(int(o) for o in converted["orders"])
        for key in ("roughness", "chain_layouts"):
            value = converted.get(key)
            if isinstance(value, str):
                value = tuple(x.strip() for x in value.split(",") if x.strip())
            if value is not None:
                converted[key] = tuple(value)
        if converted.get("roughness") is not None:
            converted["roughness"] = tuple(float(r) for r in converted["roughness"])
        return cls(**converted)

    def replace(self, **changes: Any) -> Settings:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def key(self, version: str) -> str:
        """sha256 over the canonical JSON of the settings and the satbake version."""
        payload = json.dumps({"settings": self.to_dict(), "version": version}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()
