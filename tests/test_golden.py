"""Every output byte of the shared probes' bakes against the committed hashes
(tests/helpers/golden_outputs.py says how to regenerate them after a deliberate change).  The
hashes were written by another run, so this also checks that bakes are reproducible (no write
time, no random state in any file)."""

from __future__ import annotations

import json

import pytest

from tests.helpers import golden_outputs


@pytest.mark.parametrize("case", sorted(golden_outputs.CASES))
def test_outputs_are_byte_identical_to_the_golden_hashes(tmp_path, case):
    golden = json.loads(golden_outputs.GOLDEN.read_text())[case]
    result = golden_outputs.bake_case(case, tmp_path / case)
    for probe in golden_outputs.PROBES:
        assert sorted(result[probe]) == sorted(golden[probe]), probe  # the same files
        changed = [name for name in golden[probe] if result[probe][name] != golden[probe][name]]
        assert not changed, f"{probe}: {changed} changed (a deliberate change? see golden_outputs)"
