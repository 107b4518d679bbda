"""Issue #14 [hardening] item 10 (doubtful cases, decided in docs/decisions.md): probes with no
colour channel or below the minimum size are refused, one absurd texel is warned about
(satbake.source.probe).
"""

from __future__ import annotations

import numpy as np

from tests.helpers.hardening import NO_CONFIG_BAKE, error_line, run_satbake, write_probe


def test_d10_an_alpha_only_exr_is_refused_not_baked_as_grey(tmp_path):
    """#14.10: an EXR with only an ``A`` (or ``Z``) channel: exit 3, one line, nothing in OUT;
    a lone ``Y`` channel is still grey radiance."""
    from tests.helpers.probes import write_multipart

    out = tmp_path / "out"
    for channel in ("A", "Z"):
        probe = write_multipart(
            tmp_path / f"{channel}.exr", [("", [channel], np.full((16, 32, 1), 2.0))]
        )
        run = run_satbake("bake", str(probe), "-o", str(out), *NO_CONFIG_BAKE)
        assert run.returncode == 3, run.stderr
        line = error_line(run.stderr)
        assert str(probe) in line and "no colour channel" in line, line
        assert not (out / channel).exists()
    grey = write_multipart(tmp_path / "grey.exr", [("", ["Y"], np.full((16, 32, 1), 2.0))])
    run = run_satbake("bake", str(grey), "-o", str(out), *NO_CONFIG_BAKE)
    assert run.returncode == 0, run.stderr


def test_d10_one_absurd_texel_is_warned_about_naming_file_and_texel(tmp_path):
    """#14.10: a 1e30 texel mid-image: exit 0 (a warning, not a refusal), one warning line naming
    the file and the texel; a bright but plausible sun (1e6) gives no warning."""
    pixels = np.full((16, 32, 3), 0.5)
    pixels[7, 13] = 1e30
    probe = write_probe(tmp_path / "hot.exr", pixels)
    run = run_satbake("bake", str(probe), "-o", str(tmp_path / "out"), *NO_CONFIG_BAKE)
    assert run.returncode == 0, run.stderr
    assert "Traceback" not in run.stderr
    lines = [x for x in run.stderr.splitlines() if "texel (x=13, y=7)" in x]
    assert len(lines) == 1 and str(probe) in lines[0] and "energy" in lines[0], run.stderr
    pixels[7, 13] = 1e6
    sun = write_probe(tmp_path / "sun.exr", pixels)
    quiet = run_satbake("bake", str(sun), "-o", str(tmp_path / "out"), *NO_CONFIG_BAKE)
    assert quiet.returncode == 0, quiet.stderr
    assert "texel (" not in quiet.stderr, quiet.stderr


def test_d10_a_probe_below_the_minimum_size_is_refused(tmp_path):
    """#14.10: a 2x1 (or 4x2, 8x2) equirect: exit 3, one line naming it and the minimum, nothing
    in OUT; 8x4, the documented minimum, bakes.  A cross of 1-texel faces is refused too."""
    out = tmp_path / "out"
    for width, height in ((2, 1), (4, 2), (8, 2)):
        probe = write_probe(tmp_path / f"s{width}x{height}.exr", np.ones((height, width, 3)))
        run = run_satbake(
            "bake", str(probe), "-o", str(out), *NO_CONFIG_BAKE, "--projection", "equirect"
        )
        assert run.returncode == 3, run.stderr
        line = error_line(run.stderr)
        assert str(probe) in line and "too small" in line and "8x4" in line, line
        assert not (out / probe.stem).exists()
    cross = write_probe(tmp_path / "c.exr", np.ones((3, 4, 3)))
    run = run_satbake(
        "bake", str(cross), "-o", str(out), *NO_CONFIG_BAKE, "--projection", "cross-h"
    )
    assert run.returncode == 3, run.stderr
    assert "too small" in error_line(run.stderr)
    ok = write_probe(tmp_path / "s8x4.exr", np.ones((4, 8, 3)))
    run = run_satbake("bake", str(ok), "-o", str(out), *NO_CONFIG_BAKE)
    assert run.returncode == 0, run.stderr
