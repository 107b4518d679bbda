"""Backend registry: where summed-area tables are built.

A backend turns a float32 face ``[M, M, C]`` and an :class:`~satbake.sat.tables.EncodingPlan`
into the raw table the CPU reference (:func:`satbake.sat.tables.reference_table`) defines:
exactly equal for the ``wrap`` encoding, within :meth:`SatTable.error_bound` for float ones.

Backends are import strings loaded on first use, so ``import satbake`` imports no GPU package.
``ImportError`` while loading means "not installed"; :class:`BackendUnavailable` means "installed
but no usable device here".  ``auto`` (unless ``$SATBAKE_BACKEND`` names one) takes the first of
``gl``, ``cl`` on a GPU, else ``cpu``: a GL context on Mesa llvmpipe or an OpenCL CPU device (PoCL)
builds the same tables as ``cpu`` (bit-identical), only slower, and on Linux a machine without a
GPU device node is not probed at all (context creation costs 0.1-0.3 s a process).
"""

from __future__ import annotations

import glob
import importlib
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from satbake.errors import BackendUnavailable, SettingsError
from satbake.sat.tables import EncodingPlan, SatTable, plan_encoding
from satbake.settings import BACKEND_NAMES

REGISTRY: dict[str, str] = {
    "gl": "satbake.sat.backends.gl:GLBackend",
    "cl": "satbake.sat.backends.cl:CLBackend",
    "cpu": "satbake.sat.backends.cpu:CPUBackend",
}
AUTO_ORDER = ("gl", "cl", "cpu")


@runtime_checkable
class Backend(Protocol):
    """What every backend provides.  ``build`` must be safe to call many times per open backend."""

    name: str

    def device(self) -> str:
        """Human-readable device string (renderer, platform, driver)."""
        ...

    def encodings(self) -> tuple[str, ...]:
        """The SAT encodings this backend can build."""
        ...

    def build(self, image: np.ndarray, plan: EncodingPlan) -> SatTable:
        """Build one table of a float32 C-contiguous ``[M, M, C]`` image."""
        ...

    def close(self) -> None:
        """Release the context/queue; the backend is unusable afterwards."""
        ...


def build_many(
    backend: Backend, image: np.ndarray, plans: Sequence[EncodingPlan]
) -> list[SatTable]:
    """The tables of several plans of one image, in order.

    A backend may provide ``build_many(image, plans)`` (the CPU backend does: it builds plans
    that share an input transform, such as the ``paper`` orders 1-3 of a face, in one sweep);
    otherwise this calls ``build`` once per plan.  Either way the tables are the same.
    """
    many = getattr(backend, "build_many", None)
    if many is not None:
        tables = list(many(image, plans))
        if len(tables) != len(plans):
            raise RuntimeError(f"{backend.name}.build_many returned {len(tables)} tables")
        return tables
    return [backend.build(image, plan) for plan in plans]


@dataclass(frozen=True)
class BackendStatus:
    """One row of ``satbake doctor``."""

    name: str
    available: bool
    device: str
    reason: str


def _load(name: str) -> type:
    module_name, _, attr = REGISTRY[name].partition(":")
    return getattr(importlib.import_module(module_name), attr)


def create(name: str) -> Backend:
    """Instantiate backend ``name`` (not ``auto``); raises ImportError or BackendUnavailable."""
    if name not in REGISTRY:
        raise SettingsError(f"unknown backend {name!r}; expected one of {', '.join(BACKEND_NAMES)}")
    backend: Backend = _load(name)()
    return backend


def resolve(name: str = "auto") -> Backend:
    """Open the named backend, or for ``auto`` the first of gl, cl on a GPU, else cpu."""
    return resolve_explained(name)[0]


def resolve_explained(name: str = "auto") -> tuple[Backend, list[str]]:
    """:func:`resolve`, and why ``auto`` passed over the backends before the one it opened."""
    if name == "auto":
        name = os.environ.get("SATBAKE_BACKEND", "auto")
    if name != "auto":
        try:
            return create(name), []
        except ImportError as exc:
            raise BackendUnavailable(f"backend {name!r} is not installed: {exc}") from exc
    reasons: list[str] = []
    for candidate in AUTO_ORDER:
        if candidate != "cpu" and gpu_device_nodes() is False:
            reasons.append(f"{candidate}: no GPU device node (/dev/dri/renderD*, /dev/nvidia*)")
            continue
        try:
            backend = create(candidate)
        except (ImportError, BackendUnavailable) as exc:
            reasons.append(f"{candidate}: {exc}")
            continue
        if candidate != "cpu" and getattr(backend, "profile", "gpu") in SOFTWARE_PROFILES:
            reasons.append(f"{candidate}: {backend.device()} is a software device")
            backend.close()
            continue
        return backend, reasons
    raise BackendUnavailable("no backend could start: " + "; ".join(reasons))


SOFTWARE_PROFILES = ("software", "cpu")  # gl on llvmpipe / softpipe, cl on a CPU device


def gpu_device_nodes() -> bool | None:
    """Linux: whether the machine has a GPU device node (DRM render node, NVIDIA, AMD KFD);
    None elsewhere (unknown).  Without one, GL and OpenCL can only run on the CPU."""
    if not sys.platform.startswith("linux"):
        return None
    patterns = ("/dev/dri/renderD*", "/dev/nvidia[0-9]*", "/dev/kfd")
    return any(glob.glob(pattern) for pattern in patterns)


@contextmanager
def open_backend(name: str = "auto") -> Iterator[Backend]:
    """Context manager around :func:`resolve` that closes the backend afterwards."""
    backend = resolve(name)
    try:
        yield backend
    finally:
        backend.close()


def status() -> list[BackendStatus]:
    """Probe every registered backend by creating it; for ``satbake doctor``."""
    rows = []
    for name in REGISTRY:
        try:
            backend = create(name)
        except ImportError as exc:
            rows.append(BackendStatus(name, False, "", f"not installed: {exc}"))
            continue
        except BackendUnavailable as exc:
            rows.append(BackendStatus(name, False, "", str(exc)))
            continue
        try:
            rows.append(BackendStatus(name, True, backend.device(), ""))
        finally:
            backend.close()
    return rows


def build_sat(
    image: np.ndarray,
    order: int = 1,
    backend: str = "auto",
    encoding: str = "paper",
    max_width: int | None = None,
) -> SatTable:
    """Build the order-``order`` offset SAT of an ``[M, M, C]`` float image on ``backend``.

    The public one-table entry point; the bake pipeline opens a backend once and builds many
    tables on it.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[0] != img.shape[1]:
        raise ValueError(f"build_sat needs a square [M, M, C] image, got shape {image.shape}")
    plan = plan_encoding(img, order, encoding, max_width)
    with open_backend(backend) as bk:
        return bk.build(img, plan)
