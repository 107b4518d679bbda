"""Issue #14 [hardening] item 10 (doubtful cases, decided in docs/decisions.md): ``satbake
verify`` refuses a source changed since the bake (satbake.check.verify).
"""

from __future__ import annotations

import numpy as np

from tests.helpers.hardening import NO_CONFIG_BAKE, error_line, run_satbake, write_probe


def test_d10_verify_refuses_a_source_changed_since_the_bake(tmp_path):
    """#14.10: verify after the source changed: exit 3, one line naming it; the flag overrides."""
    sky = tmp_path / "sky.exr"
    rng = np.random.default_rng(10)
    write_probe(sky, rng.uniform(0.1, 2.0, (16, 32, 3)))
    out = tmp_path / "out"
    bake = run_satbake("bake", str(sky), "-o", str(out), *NO_CONFIG_BAKE, "--outputs", "irradiance")
    assert bake.returncode == 0, bake.stderr
    folder = out / "sky"
    assert run_satbake("verify", str(folder), "--samples", "16").returncode == 0
    write_probe(sky, rng.uniform(0.1, 2.0, (16, 32, 3)))  # same size and name, other texels
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    run = run_satbake("verify", str(folder), "--samples", "16")
    assert run.returncode == 3, run.stderr
    line = error_line(run.stderr)
    assert str(sky) in line and "changed since the bake" in line, line
    assert "%" not in run.stdout  # no error figures against another image
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before
    anyway = run_satbake("verify", str(folder), "--samples", "16", "--allow-changed-source")
    assert anyway.returncode == 0, anyway.stderr
