"""One frozen Settings object for everything that changes a bake's output.

The API (``satbake.bake(..., **settings)``), the CLI flags and the daemon all build a
:class:`Settings`; :meth:`Settings.key` hashes the fields that change output bytes, so the same
probe + settings always lands in the same cache entry.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from satbake.errors import SettingsError
from satbake.sat import ENCODINGS, ORDERS

OUTPUT_KINDS = ("faces", "sat")
EXR_COMPRESSIONS = ("none", "zip", "zips", "piz", "rle", "b44", "dwaa", "dwab", "pxr24", "zstd")


@dataclass(frozen=True)
class Settings:
    """Bake settings.  Sizes in texels; angles in degrees; memory in bytes.

    ``face_size`` None picks the largest power of two <= 2 W / pi of an equirect source (about one
    face texel per source texel at the face centre), clamped to [64, 2048].  ``max_width`` is the
    widest SAT kernel the outputs support (default N / 8); it sets the padding
    ``P = n (max_width + 1) / 2 + 1`` for the highest order written.
    """

    # Probe reading (satbake.probe.load_probe)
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
    # Outputs
    outputs: tuple[str, ...] = OUTPUT_KINDS
    exr_compression: str = "zip"
    extra: Mapping[str, Any] = field(default_factory=dict)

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
        unknown = set(self.outputs) - set(OUTPUT_KINDS)
        if unknown:
            raise SettingsError(f"unknown outputs {sorted(unknown)}; expected {OUTPUT_KINDS}")
        if self.exr_compression not in EXR_COMPRESSIONS:
            raise SettingsError(
                f"exr_compression must be one of {', '.join(EXR_COMPRESSIONS)}, "
                f"not {self.exr_compression!r}"
            )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> Settings:
        """Settings from a dict (API keywords, TOML tables); unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise SettingsError(f"unknown setting(s) {', '.join(unknown)}")
        converted = dict(values)
        for key in ("orders", "outputs"):
            if key in converted and not isinstance(converted[key], tuple):
                value = converted[key]
                converted[key] = tuple(value.split(",") if isinstance(value, str) else value)
        if "orders" in converted:
            converted["orders"] = tuple(int(o) for o in converted["orders"])
        return cls(**converted)

    def replace(self, **changes: Any) -> Settings:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["extra"] = dict(self.extra)
        return data

    def key(self, version: str) -> str:
        """sha256 over the canonical JSON of the settings and the satbake version."""
        payload = json.dumps({"settings": self.to_dict(), "version": version}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()
