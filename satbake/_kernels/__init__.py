"""The one loader for GLSL (``gl/``) and OpenCL C (``cl/``) kernel sources.

Sources live in files beside this module, never in Python strings: ``gl/`` (GLSL compute and
fragment kernels, the runtime shader under ``gl/runtime/``, its example material under
``gl/examples/``) and ``cl/`` (OpenCL C).  The wheel carries them as package data, so a checkout
and an installed package resolve them the same way (one lookup root per language).

:func:`source` returns one flattened string: every ``#include "name"`` line is replaced by that
file's text, resolved against (a) the including file's folder, (b) ``<root>/include`` and (c)
``<root>``; a name that resolves nowhere raises :class:`MissingInclude` (never a silent skip).
Each file is included at most once per source (``#pragma once`` semantics), so headers need no
guards.  ``defines`` become ``#define NAME VALUE`` lines placed right after a GLSL ``#version``
line (which must stay first) or at the very top of other sources.  Results are cached; call
:func:`clear_cache` after editing kernels in a running process.

:func:`sources_hash` is a sha256 over every file under both roots (relative path and bytes); the
bake manifest and settings key record it so outputs are tied to the kernels that made them.
"""

from __future__ import annotations

import functools
import hashlib
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

LANGS = ("gl", "cl")
_PACKAGE_DIR = Path(__file__).resolve().parent
_INCLUDE = re.compile(r'^[ \t]*#[ \t]*include[ \t]+"([^"]+)"[ \t]*(?://.*)?$')
_VERSION = re.compile(r"^[ \t]*#[ \t]*version\b")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

DefineValue = int | float | str | bool


class MissingInclude(FileNotFoundError):
    """A kernel source or one of its ``#include "..."`` files does not exist."""


def root(lang: str) -> Path:
    """Folder holding the ``lang`` (``"gl"`` or ``"cl"``) sources, inside this package."""
    if lang not in LANGS:
        raise ValueError(f"unknown kernel language {lang!r}; expected one of {LANGS}")
    folder = _PACKAGE_DIR / lang
    if not folder.is_dir():
        raise MissingInclude(f"no {lang}/ kernel folder: looked in {folder}")
    return folder


def _format_define(name: str, value: DefineValue) -> str:
    if not _IDENT.match(name):
        raise ValueError(f"invalid #define name {name!r}")
    if isinstance(value, bool):
        text = "1" if value else "0"
    elif isinstance(value, int):
        text = str(value)
    elif isinstance(value, float):
        text = repr(value)
        if "e" not in text and "." not in text and "n" not in text:
            text += ".0"
    elif isinstance(value, str) and "\n" not in value:
        text = value
    else:
        raise ValueError(f"#define {name}: unsupported value {value!r}")
    return f"#define {name} {text}"


@functools.cache
def _read(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def _resolve(name: str, including_dir: Path, base: Path) -> Path:
    for folder in (including_dir, base / "include", base):
        candidate = (folder / name).resolve()
        if candidate.is_file():
            return candidate
    raise MissingInclude(
        f'#include "{name}" not found in {including_dir}, {base / "include"} or {base}'
    )


def _flatten(path: Path, base: Path, seen: set[Path]) -> list[str]:
    seen.add(path)  # before recursing: include-once also ends include cycles
    out: list[str] = []
    for line in _read(path).splitlines():
        match = _INCLUDE.match(line)
        if match is None:
            out.append(line)
            continue
        target = _resolve(match.group(1), path.parent, base)
        if target not in seen:
            out.extend(_flatten(target, base, seen))
    return out


@functools.lru_cache(maxsize=256)
def _source_cached(lang: str, name: str, defines: tuple[tuple[str, DefineValue], ...]) -> str:
    base = root(lang)
    path = (base / name).resolve()
    if not path.is_file():
        raise MissingInclude(f"kernel source {name!r} not found in {base}")
    lines = _flatten(path, base, set())
    define_lines = [_format_define(k, v) for k, v in defines]
    at = 0
    for index, line in enumerate(lines):
        if _VERSION.match(line):
            at = index + 1
            break
    return "\n".join([*lines[:at], *define_lines, *lines[at:]]) + "\n"


def source(lang: str, name: str, defines: Mapping[str, DefineValue] | None = None) -> str:
    """Flattened text of kernel ``name`` (a path relative to :func:`root`) with ``defines``."""
    items = tuple(sorted((defines or {}).items()))
    return _source_cached(lang, name, items)


@functools.lru_cache(maxsize=1)
def sources_hash() -> str:
    """sha256 hex digest over every file under the ``gl`` and ``cl`` roots."""
    digest = hashlib.sha256()
    for lang in LANGS:
        base = root(lang)
        for path in sorted(p for p in base.rglob("*") if p.is_file()):
            if "__pycache__" in path.parts:
                continue
            digest.update(f"{lang}/{path.relative_to(base).as_posix()}".encode())
            digest.update(b"\0")
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()


@dataclass(frozen=True)
class ValueType:
    """The scalar a table is built in on GL / CL: ``SAT_TYPE`` define, bytes, numpy storage.

    ``table_words`` is the number of storage words per channel of :attr:`dtype`; a built table
    viewed as :attr:`view` gets ``reference_table``'s dtype and trailing axis (``limbs``).
    """

    code: int  # SAT_TYPE: 0 float32, 1 uint64, 2 128-bit (lo, hi uint64)
    nbytes: int
    dtype: str  # storage dtype on the device / in numpy
    table_words: int
    view: str  # dtype of the returned table
    limbs: int  # trailing axis of the returned table (0: none)


VALUE_TYPES = {
    "paper": ValueType(0, 4, "float32", 1, "float32", 0),
    "wrap64": ValueType(1, 8, "uint64", 1, "uint32", 2),
    "wrap128": ValueType(2, 16, "uint64", 2, "uint32", 4),
}


def value_type(encoding: str, bits: int = 0) -> ValueType:
    """:class:`ValueType` of an encoding (``bits`` 64 / 128 for ``wrap``); ValueError otherwise."""
    key = encoding if encoding != "wrap" else f"wrap{bits}"
    if key not in VALUE_TYPES:
        raise ValueError(f"no GPU value type for encoding {encoding!r} ({bits} bits)")
    return VALUE_TYPES[key]


def clear_cache() -> None:
    """Forget cached file contents, flattened sources and the hash (after editing kernels)."""
    _read.cache_clear()
    _source_cached.cache_clear()
    sources_hash.cache_clear()
