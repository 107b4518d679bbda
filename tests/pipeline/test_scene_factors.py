"""Issue #14 [hardening] item 5: NaN / infinite / out-of-range material factors
(satbake.pipeline.scene).
"""

from __future__ import annotations

import json
import math

import pytest
from satbake_cli import main

from satbake.pipeline.scene import analyse_scene
from satbake.settings import Settings
from tests.helpers.hardening import FAST_BAKE, constant_probe, material_library


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity"])
def test_h5_unknown_roughness_keeps_every_chain_level_with_a_note(tmp_path, value):
    """#14.5: roughness NaN / inf is unknown: the full range [0, 1] (no level skipped), a note."""
    material = '{"name": "brass", "pbrMetallicRoughness": {"roughnessFactor": ' + value + "}}"
    needs = analyse_scene(material_library(tmp_path / "s.gltf", material))
    assert needs.roughness == ((0.0, 1.0),)
    assert any("brass" in n and "roughnessFactor" in n and "unknown" in n for n in needs.notes)
    settings, skipped = needs.apply(Settings())
    assert not [s for s in skipped if s["what"].startswith("chain")], skipped
    assert settings.roughness is None  # every level of the default 6 kept


@pytest.mark.parametrize("value, clamped", [("-1", 0.0), ("5", 1.0), ("1e300", 1.0)])
def test_h5_out_of_range_roughness_is_clamped_with_a_note(tmp_path, value, clamped):
    material = '{"name": "brass", "pbrMetallicRoughness": {"roughnessFactor": ' + value + "}}"
    needs = analyse_scene(material_library(tmp_path / "s.gltf", material))
    assert needs.roughness == ((clamped, clamped),)
    (note,) = [n for n in needs.notes if "roughnessFactor" in n]
    assert "brass" in note and "clamped" in note, note


@pytest.mark.parametrize(
    "material",
    [
        '{"name": "m", "pbrMetallicRoughness": {"metallicFactor": NaN}}',
        '{"name": "m", "extensions": {"KHR_materials_pbrSpecularGlossiness": '
        '{"diffuseFactor": [0, NaN, 0, 1]}}}',
    ],
)
def test_h5_unknown_metallic_or_diffuse_keeps_diffuse_outputs(tmp_path, material):
    """#14.5: NaN metallic / diffuse colour is unknown: diffuse lighting kept, with a note."""
    needs = analyse_scene(material_library(tmp_path / "s.gltf", material))
    assert needs.diffuse is True
    assert any("m:" in n and "unknown" in n for n in needs.notes), needs.notes


@pytest.mark.parametrize(
    "extension, lobe",
    [
        (
            '"KHR_materials_clearcoat": {"clearcoatFactor": 1, "clearcoatRoughnessFactor": NaN}',
            (0.0, 1.0),
        ),
        # an unknown coat factor keeps the coat (its roughness, 0 by default, is known)
        ('"KHR_materials_clearcoat": {"clearcoatFactor": NaN}', (0.0, 0.0)),
        ('"KHR_materials_pbrSpecularGlossiness": {"glossinessFactor": NaN}', (0.0, 1.0)),
    ],
)
def test_h5_unknown_extension_factors_take_the_safe_range(tmp_path, extension, lobe):
    """#14.5: NaN in an extension's factor: the safe choice (full range, coat kept), a note."""
    material = '{"name": "coat", "extensions": {' + extension + "}}"
    needs = analyse_scene(material_library(tmp_path / "s.gltf", material))
    assert lobe in needs.roughness, needs.roughness
    assert any("coat" in n and "unknown" in n for n in needs.notes), needs.notes


def test_h5_cli_prints_the_note_and_bakes_every_level(tmp_path, capsys):
    """#14.5 end to end: the note is on stderr naming the material; no chain level skipped."""
    material = '{"name": "brass", "pbrMetallicRoughness": {"roughnessFactor": NaN}}'
    scene = material_library(tmp_path / "s.gltf", material)
    out = tmp_path / "out"
    probe = constant_probe(tmp_path / "sky.exr")
    args = ["bake", str(probe), "-o", str(out), *FAST_BAKE, "--no-config"]
    args += ["--scene", str(scene), "--outputs", "faces,chain", "--levels", "3", "--format", "exr"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert any(
        "note" in line and "brass" in line and "unknown" in line for line in err.splitlines()
    )
    manifest = json.loads((out / "sky" / "manifest.json").read_text())
    levels = sorted({e["roughness"] for e in manifest["files"] if e["role"] == "chain"})
    assert levels == [0.0, 0.5, 1.0]
    assert not math.isnan(sum(levels))
