"""Every numbered example runs and checks itself."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.paths import ROOT

EXAMPLES = sorted(p for p in (ROOT / "examples").iterdir() if p.name[:2].isdigit())


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(example: Path, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")])}
    satbake_cli = Path(sys.executable).with_name("satbake")
    if not satbake_cli.exists():  # a venv without the console script: a wrapper does the same
        satbake_cli = tmp_path / "satbake"
        satbake_cli.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m satbake_cli "$@"\n')
        satbake_cli.chmod(0o755)
    env["SATBAKE"] = str(satbake_cli)
    cmd = ["bash", str(example)] if example.suffix == ".sh" else [sys.executable, str(example)]
    result = subprocess.run(
        [*cmd, str(tmp_path / "out")], env=env, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip(), "an example says what it did"
