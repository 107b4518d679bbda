"""What the issue #14 hardening tests share: small bakes of the real command, tiny probe files.

The hardening tests (one module per defect, in the folder of the stage that fixes it: service
naming and signals, pipeline cache integrity, scene textures and factors, the CLI's errors, the
source's pole energy and doubtful probes) run the installed ``satbake`` on files made here:

- :data:`FAST_BAKE`: the smallest bake the CLI takes (faces of 16, order 1, the CPU backend, one
  job); :data:`NO_CONFIG_BAKE`: the same without reading a config file, default jobs;
- :func:`run_satbake`: ``satbake ARGS`` as a subprocess (60 s bound), output captured as text;
- :func:`write_probe` / :func:`constant_probe`: a probe file from pixels / an 8 x 16 constant;
- :func:`error_line`: the one error line of a run that failed cleanly (no traceback);
- :func:`file_tree`: a folder's files and bytes, to check a result was left as it was;
- :func:`material_library`: a glTF with materials and no meshes (every material counts).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from satbake.config import CACHE_DIRNAME
from tests.helpers.paths import ROOT
from tests.helpers.probes import write_image

FAST_BAKE = ["--face-size", "16", "--orders", "1", "--backend", "cpu", "--jobs", "1"]
NO_CONFIG_BAKE = ["--no-config", "--face-size", "16", "--orders", "1", "--backend", "cpu"]


def run_satbake(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The installed ``satbake ARGS`` (beside this Python), run to its end within 60 s."""
    exe = Path(sys.executable).with_name("satbake")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=60, cwd=cwd)


def start_satbake(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """``python -m satbake_cli ARGS`` from this checkout, started (not waited for), its output
    piped: for tests that signal or race it."""
    environment = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")]),
        **(env or {}),
    }
    return subprocess.Popen(
        [sys.executable, "-m", "satbake_cli", *args],
        env=environment,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def write_probe(path: Path, pixels: np.ndarray) -> Path:
    """A float32 probe file of ``pixels [H, W, C]`` (format from the extension); folders made."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_image(path, np.ascontiguousarray(pixels, np.float32))


def constant_probe(path: Path, value: float = 1.0) -> Path:
    """An 8 x 16 equirect probe of constant radiance ``value``."""
    return write_probe(path, np.full((8, 16, 3), value, np.float32))


def error_line(stderr: str) -> str:
    """The one line of ``stderr`` that holds ``error``; fails on a traceback or on more lines."""
    assert "Traceback" not in stderr, stderr
    (line,) = [x for x in stderr.splitlines() if "error" in x]
    return line


def file_tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (its path from ``root``: its bytes), the cache folder left out."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and CACHE_DIRNAME not in p.parts
    }


def material_library(path: Path, material: str) -> Path:
    """A material library (no meshes: every material counts) holding one material's JSON."""
    path.write_text('{"asset": {"version": "2.0"}, "materials": [' + material + "]}")
    return path
