"""``manifest.json``: the one place an engine or a test learns what a bake wrote.

Schema (``docs/outputs.md``; field names are stable once released)::

    satbake_version, manifest_version, convention ("satbake-dp-y/1": docs/conventions.md),
    input {path, sha256, format, projection, source_colorspace,
           colour {source, chromaticities, matrix}, report},
    working_space, ocio_config, face_size (N), padding (P), texels (M = N + 2P), supersample,
    backend {name, device}, settings {...},
    files: [{role, path, part?, face?, ...}],   # paths relative to the manifest
    skipped: [{what, why}], timings {stage: seconds}

File roles: ``face`` (face radiance; ``face``), ``sat`` (``face``, ``order``, ``encoding``,
``offset`` per channel, and the encoding's parameters: see :meth:`EncodingPlan.manifest`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

CONVENTION = "satbake-dp-y/1"
MANIFEST_VERSION = 1
MANIFEST_NAME = "manifest.json"


def file_entry(role: str, path: str, **fields: Any) -> dict[str, Any]:
    """One ``files`` entry: role, path relative to the manifest, plus role-specific fields."""
    return {"role": role, "path": path, **fields}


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
