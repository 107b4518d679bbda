"""The output-folder naming policy of ``satbake bake``: one safe, unique folder per probe.

Every probe of a batch gets one folder name directly inside OUT (:func:`plan`):

* **Safe.**  The probe's stem (``{face}`` removed) is cleaned: NFC-normalised; any character
  other than a letter, a digit or ``._-`` becomes ``_``; leading dots and dashes and trailing
  dots are dropped; at most :data:`MAX_NAME_BYTES` bytes of UTF-8; a Windows device name
  (``con``, ``nul``, ``com1``...) gets ``_`` after it; an empty result becomes ``probe``.  So a
  name is one path component, never ``.``, ``..``, OUT's parent, hidden (the cache, the staging
  folders ``.<name>.*.partial``/``.old`` and the daemon's files all start with a dot) or a
  separator.
* **Unique.**  Names are compared case-folded (NFKC), as a case-insensitive file system would.
  Probes whose cleaned stems collide get the fewest trailing parent-folder names that tell them
  apart put in front (``A/d/x.exr`` and ``B/d/x.exr``: ``A_d_x``, ``B_d_x``).  A name that is
  still shared, or is reserved (a cache folder inside OUT with an ordinary name), goes to one
  probe and the others get ``-2``, ``-3``... (skipping any name another probe has).  A probe whose
  name is its own stem always keeps it.
* **Deterministic.**  The same set of inputs gives the same names, whatever their order.

A probe whose folder is not its stem carries the reason (``Naming.renamed``); ``satbake bake``
prints it as a note and lists it in the JSON summary.
"""

from __future__ import annotations

import os
import unicodedata
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePath

__all__ = ["MAX_NAME_BYTES", "Naming", "clean", "key", "plan"]

MAX_NAME_BYTES = 120  # leaves room for ".<name>.<8 random>.partial" within a 255-byte file name
_DEVICES = frozenset(
    ["con", "prn", "aux", "nul"] + [f"{p}{n}" for p in ("com", "lpt") for n in "0123456789"]
)


@dataclass(frozen=True)
class Naming:
    """One probe's folder: ``name`` inside OUT; ``renamed`` says why it is not the stem ('')."""

    probe: str
    stem: str
    name: str
    renamed: str = ""


def _truncate(text: str, limit: int) -> str:
    while len(text.encode("utf-8", "surrogatepass")) > limit:
        text = text[:-1]
    return text


def clean(component: str, fallback: str = "probe") -> str:
    """A safe single file-name component (see the module docstring); ``fallback`` if empty."""
    text = unicodedata.normalize("NFC", component)
    chars = [c if (c.isalnum() or c in "._-") and c.isprintable() else "_" for c in text]
    text = _truncate("".join(chars).lstrip(".-"), MAX_NAME_BYTES).rstrip(".")
    head, dot, rest = text.partition(".")
    if head.casefold() in _DEVICES:
        text = _truncate(f"{head}_{dot}{rest}", MAX_NAME_BYTES).rstrip(".")
    return text or fallback


def key(name: str) -> str:
    """What two names are compared by: equal keys would be one folder somewhere."""
    return unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", name).casefold())


def _suffixed(name: str, n: int) -> str:
    tail = f"-{n}"
    return _truncate(name, MAX_NAME_BYTES - len(tail)).rstrip(".") + tail


def _stem_and_parents(probe: str) -> tuple[str, list[str]]:
    path = PurePath(probe.replace("{face}", ""))
    parents = [clean(p, "") for p in path.parent.parts if p != path.anchor]
    return path.stem, [p for p in parents if p]


def plan(probes: Sequence[str | os.PathLike[str]], reserved: Iterable[str] = ()) -> list[Naming]:
    """One :class:`Naming` per probe, in input order; ``reserved``: names no probe may take."""
    texts = [os.fspath(p) for p in probes]
    split = [_stem_and_parents(t) for t in texts]
    stems = [s for s, _ in split]
    bases = [clean(s) for s in stems]
    notes: list[list[str]] = [
        [] if b == s else [f"stem {s!r} is not a safe folder name"]
        for s, b in zip(stems, bases, strict=True)
    ]
    candidates = list(bases)
    groups: dict[str, list[int]] = {}
    for i, base in enumerate(bases):
        groups.setdefault(key(base), []).append(i)
    for members in groups.values():
        if len(members) < 2:
            continue
        depth_max = max(len(split[i][1]) for i in members)
        best, best_count = 0, len({key(bases[i]) for i in members})
        for depth in range(1, depth_max + 1):
            count = len({key("_".join([*split[i][1][-depth:], bases[i]])) for i in members})
            if count > best_count:
                best, best_count = depth, count
        if best:
            for i in members:
                qualified = "_".join([*split[i][1][-best:], bases[i]])
                candidates[i] = _truncate(qualified, MAX_NAME_BYTES).rstrip(".")
                notes[i].append(f"stem {bases[i]!r} is shared by {len(members)} probes")
    reserved_keys = {key(r) for r in reserved}
    wanted: dict[str, int] = {}
    for c in candidates:
        wanted[key(c)] = wanted.get(key(c), 0) + 1
    taken = set(reserved_keys)
    names: list[str | None] = [None] * len(texts)
    for i, c in enumerate(candidates):  # a name only one probe wants, and not reserved
        if wanted[key(c)] == 1 and key(c) not in reserved_keys:
            names[i] = c
            taken.add(key(c))
    # The rest in an order that depends only on the set: a probe whose name is its stem first.
    rest = sorted(
        (i for i in range(len(texts)) if names[i] is None),
        key=lambda i: (key(candidates[i]), candidates[i] != stems[i], texts[i], i),
    )
    suffix_pool = {key(c) for c in candidates}  # never hand out a name another probe wants
    for i in rest:
        c = candidates[i]
        if key(c) not in taken:
            names[i] = c
            taken.add(key(c))
            continue
        notes[i].append(f"{c!r} is {'reserved' if key(c) in reserved_keys else 'taken'}")
        n = 2
        while key(_suffixed(c, n)) in taken or key(_suffixed(c, n)) in suffix_pool:
            n += 1
        names[i] = _suffixed(c, n)
        taken.add(key(names[i] or ""))
    return [
        Naming(t, s, n or "", "; ".join(note) if n != s else "")
        for t, s, n, note in zip(texts, stems, names, notes, strict=True)
    ]


def reserved_in(out: str | os.PathLike[str], *folders: str | os.PathLike[str] | None) -> list[str]:
    """The names directly inside ``out`` that ``folders`` (a cache folder...) occupy."""
    names = []
    root = Path(os.path.abspath(out))
    for folder in folders:
        if folder is None:
            continue
        try:
            inside = Path(os.path.abspath(folder)).relative_to(root)
        except ValueError:
            continue
        if inside.parts:
            names.append(inside.parts[0])
    return names
