"""Issue #14 [hardening] item 10 (doubtful cases, decided in docs/decisions.md): a bake into the
OUT of a running ``satbake watch`` is refused (satbake.formats.atomic, satbake.service.watch).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from tests.helpers.hardening import NO_CONFIG_BAKE, error_line, run_satbake, write_probe


def test_d10_bake_into_a_running_daemons_out_is_refused(tmp_path):
    """#14.10: ``satbake bake`` into OUT a live ``satbake watch`` owns: exit 7, one line naming
    OUT, the daemon's result byte-identical; once the daemon stops, the same bake works."""
    import signal
    import time

    inbox, out = tmp_path / "inbox", tmp_path / "out"
    inbox.mkdir()
    write_probe(inbox / "sky.exr", np.full((16, 32, 3), 1.0))
    exe = Path(sys.executable).with_name("satbake")
    daemon = subprocess.Popen(
        [str(exe), "watch", str(inbox), "-o", str(out), "--settle", "0", *NO_CONFIG_BAKE],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        manifest = out / "sky" / "manifest.json"
        while not manifest.exists():
            assert daemon.poll() is None, daemon.stderr.read() if daemon.stderr else ""
            assert time.monotonic() < deadline, "the daemon never baked"
            time.sleep(0.1)
        time.sleep(0.5)  # let the daemon finish its bookkeeping
        before = {
            p.relative_to(out): p.read_bytes() for p in (out / "sky").rglob("*") if p.is_file()
        }
        other = write_probe(tmp_path / "sky.exr", np.full((16, 32, 3), 3.0))
        run = run_satbake("bake", str(other), "-o", str(out), *NO_CONFIG_BAKE, "--force")
        assert run.returncode == 7, run.stderr
        line = error_line(run.stderr)
        assert str(out) in line and "satbake watch" in line, line
        after = {
            p.relative_to(out): p.read_bytes() for p in (out / "sky").rglob("*") if p.is_file()
        }
        assert after == before
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=60)
    run = run_satbake("bake", str(other), "-o", str(out), *NO_CONFIG_BAKE, "--force")
    assert run.returncode == 0, run.stderr


def test_d10_the_bake_side_lock_name_is_the_daemons():
    """#14.10: ``satbake.formats.atomic`` names the daemon's lock without importing the daemon."""
    from satbake.formats import atomic as staging
    from satbake.service import watch as watchfolder

    assert staging.WATCH_LOCK_NAME == watchfolder.LOCK_NAME
