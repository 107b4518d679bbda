"""For the store tests: every output file of an OUT on an fsspec store, as
:func:`tests.helpers.dask_tasks.output_tree` gives a local OUT's, so the two compare equal when
their files are the same bytes.  The manifests also leave out ``input.path``: a store's is the
probe's URL, a local bake's its path."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import fsspec

from tests.helpers.dask_tasks import output_tree


def _normal(manifest: dict[str, Any]) -> dict[str, Any]:
    manifest.pop("timings")
    manifest["cache"] = {"key": manifest["cache"]["key"]}
    manifest["backend"].pop("device")
    manifest["backend"].pop("cached", None)
    manifest["input"].pop("path")
    return manifest


def store_tree(url: str) -> dict[str, object]:
    """Every file under ``url`` but the hidden ones (cache, staging), manifests normalised."""
    fs, root = fsspec.core.url_to_fs(url)
    prefix = root.rstrip("/") + "/"
    found: dict[str, object] = {}
    for path in sorted(fs.find(root)):
        rel = str(path)[len(prefix) :]
        if rel.startswith("."):
            continue
        data = fs.cat_file(path)
        found[rel] = _normal(json.loads(data)) if rel.endswith("/manifest.json") else data
    return found


def local_tree(out: Path) -> dict[str, object]:
    """:func:`output_tree` of a local OUT, its manifests without ``input.path`` too."""
    tree = output_tree(out)
    for rel, value in tree.items():
        if rel.endswith("/manifest.json"):
            assert isinstance(value, dict)
            value["input"].pop("path")
    return tree


def hidden(url: str) -> list[str]:
    """What is left under ``url`` that a batch should have removed: staging prefixes, claims."""
    fs, root = fsspec.core.url_to_fs(url)
    return [str(p) for p in fs.find(root) if ".partial" in str(p) or str(p).endswith(".claim")]
