"""Where the test suite finds the checkout, the shared probes and the example probe."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHARED_PROBES = ROOT.parent / "shared" / "probes"
EXAMPLE_PROBE = ROOT / "examples" / "probes" / "courtyard.exr"


def shared_probes() -> list[Path]:
    """The three CC0 probes beside the checkout (CI lays ../shared beside its clone)."""
    probes = sorted(SHARED_PROBES.glob("*.exr"))
    assert probes, f"no shared probes found in {SHARED_PROBES}"
    return probes
