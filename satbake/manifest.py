"""``manifest.json``: the one place an engine or a test learns what a bake wrote.

Schema (``docs/outputs.md``; field names are stable once released)::

    satbake_version, manifest_version, convention ("satbake-dp-y/1": docs/conventions.md),
    input {path, sha256, format, projection, source_colorspace,
           colour {source, chromaticities, matrix}, report},
    working_space, ocio_config, face_size (N), padding (P), texels (M = N + 2P), max_width,
    supersample, resampling, working_face_size?,
    backend {name, device}, settings {...},
    files: [{role, path, part?, face?, ...}],   # paths relative to the manifest
    skipped: [{what, why}], timings {stage: seconds},
    scene?, cache?, prefilter?, brdf_lut?        # sections of the stages that ran

File roles: ``face`` (face radiance; ``face``), ``sat`` (``face``, ``order``, ``encoding``,
``offset`` per channel, and the encoding's parameters: see :meth:`EncodingPlan.manifest`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from satbake._version import __version__

CONVENTION = "satbake-dp-y/1"
MANIFEST_VERSION = 1
MANIFEST_NAME = "manifest.json"


def build_manifest(
    *,
    input: dict[str, Any],
    layout: dict[str, Any],
    backend: dict[str, str],
    settings: dict[str, Any],
    files: list[dict[str, Any]],
    skipped: list[dict[str, Any]],
    timings: dict[str, float],
    sections: dict[str, Any],
) -> dict[str, Any]:
    """The manifest of a bake, built once from its parts (the schema above): ``layout`` the
    faces' fields (``working_space`` .. ``resampling``), ``sections`` the stages' own."""
    return {
        "satbake_version": __version__,
        "manifest_version": MANIFEST_VERSION,
        "convention": CONVENTION,
        "input": input,
        **layout,
        "backend": backend,
        "settings": settings,
        "files": files,
        "skipped": skipped,
        "timings": {stage: round(seconds, 6) for stage, seconds in timings.items()},
        **sections,
    }


def file_entry(role: str, path: str, **fields: Any) -> dict[str, Any]:
    """One ``files`` entry: role, path relative to the manifest, plus role-specific fields."""
    return {"role": role, "path": path, **fields}


def exr_entries(
    role: str, path: str, parts: Sequence[tuple[str, Any, Mapping[str, Any]]], **fields: Any
) -> list[dict[str, Any]]:
    """The ``files`` entries of one EXR, one per part ``(part name, array, attributes)``: its
    ``face`` attribute, pixel type (``uint32`` limbs, else ``float32``) and array shape."""
    return [
        file_entry(
            role,
            path,
            part=part,
            face=attributes["face"],
            format="exr",
            pixel_type="uint32" if str(data.dtype) == "uint32" else "float32",
            shape=list(data.shape),
            **fields,
        )
        for part, data, attributes in parts
    ]


def read_manifest(folder: str | Path) -> dict[str, Any]:
    """Load ``folder/manifest.json`` (or the manifest file itself)."""
    path = Path(folder)
    if path.is_dir():
        path = path / MANIFEST_NAME
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def entries(manifest: dict[str, Any], role: str, **match: Any) -> list[dict[str, Any]]:
    """The ``files`` entries of ``role`` whose fields equal ``match``."""
    return [
        f
        for f in manifest["files"]
        if f["role"] == role and all(f.get(k) == v for k, v in match.items())
    ]
