"""Scene skipping: glTF materials -> the roughness levels, diffuse and SAT orders a bake needs.

Guards against: baking chain levels, irradiance or tables no material can ever read (wasted
minutes per probe in an asset pipeline), and, worse, skipping a level a material *does* read
(the runtime would interpolate towards a level that is missing).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from typing import Any

import pytest
from satbake_cli import main

from satbake.errors import ExitCode
from satbake.manifest import read_manifest
from satbake.pipeline import scene
from satbake.pipeline.flow import bake
from satbake.pipeline.scene import SceneError, analyse_scene, levels_needed, plan
from satbake.settings import Settings
from tests.helpers.paths import EXAMPLE_PROBE
from tests.helpers.scenes import Mat, build_scene, mr_texture, quantised

GRID = (0.0, 0.25, 0.5, 0.75, 1.0)


def chain_settings(**changes: Any) -> Settings:
    """Chain, irradiance and SH outputs over the five levels ``GRID`` (levels = 5)."""
    base = Settings(outputs=("chain", "irradiance", "sh"), levels=5, face_size=16, backend="cpu")
    return base.replace(**changes)


def _levels(needs: scene.SceneNeeds) -> list[float]:
    assert needs.roughness is not None
    return sorted(levels_needed(GRID, needs.roughness))


def test_levels_used_plus_their_interpolation_neighbours():
    """A value between two levels needs both; a value on a level needs only it."""
    assert sorted(levels_needed(GRID, [(0.5, 0.5)])) == [0.5]
    assert sorted(levels_needed(GRID, [(0.3, 0.3)])) == [0.25, 0.5]
    assert sorted(levels_needed(GRID, [(0.3, 0.6)])) == [0.25, 0.5, 0.75]
    assert sorted(levels_needed(GRID, [(0.0, 0.0), (0.9, 1.0)])) == [0.0, 0.75, 1.0]
    assert sorted(levels_needed((0.2, 0.8), [(0.0, 0.1)])) == [0.2]  # below the grid: clamps


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_factors_and_texture_ranges_decide_levels_and_diffuse(tmp_path, suffix):
    """Factor x texture range (G roughness, B metallic), through both containers."""
    tex = mr_texture(tmp_path / "mr.png", roughness=(0.4, 0.6), metallic=(1.0, 1.0))
    path = build_scene(
        tmp_path / f"scene{suffix}",
        [Mat("chrome", roughness=0.5, metallic=1.0), Mat("brushed", 1.0, 1.0, texture=tex)],
    )
    needs = analyse_scene(path)
    lo, hi = quantised(0.4), quantised(0.6)
    assert needs.roughness == ((lo, hi), (0.5, 0.5)), needs.roughness
    assert _levels(needs) == [0.25, 0.5, 0.75]
    assert needs.diffuse is False and "fully metallic" in needs.diffuse_reason
    print(f"\n{suffix}: roughness {needs.roughness}, levels {_levels(needs)} of {GRID}")


def test_any_non_metal_needs_diffuse(tmp_path):
    tex = mr_texture(tmp_path / "mr.png", roughness=(0.2, 0.2), metallic=(0.0, 1.0))
    needs = analyse_scene(build_scene(tmp_path / "s.glb", [Mat("mixed", 1.0, 1.0, texture=tex)]))
    assert needs.diffuse is True
    needs = analyse_scene(build_scene(tmp_path / "p.glb", [Mat("plastic", 0.5, metallic=0.0)]))
    assert needs.diffuse is True and _levels(needs) == [0.5]


def test_factor_scales_the_texture_range(tmp_path):
    tex = mr_texture(tmp_path / "mr.png", roughness=(0.2, 1.0), metallic=(1.0, 1.0))
    needs = analyse_scene(build_scene(tmp_path / "s.gltf", [Mat("m", 0.5, 1.0, texture=tex)]))
    assert needs.roughness == ((round(0.5 * quantised(0.2), 6), 0.5),)
    assert _levels(needs) == [0.0, 0.25, 0.5]


def test_only_used_materials_count_and_default_material_is_rough_metal(tmp_path):
    """Materials no primitive uses are ignored; a primitive with no material is glTF's default."""
    path = build_scene(
        tmp_path / "s.glb",
        [Mat("unused plastic", 0.1, 0.0, used=False), Mat("gold", 0.75, 1.0)],
        default_primitive=True,
    )
    needs = analyse_scene(path)
    assert needs.roughness == ((0.75, 0.75), (1.0, 1.0))
    assert needs.diffuse is False
    assert _levels(needs) == [0.75, 1.0]
    assert [m.name for m in needs.materials] == ["", "gold"]


def test_extensions_unlit_clearcoat_specular_glossiness(tmp_path):
    mats = [
        Mat("sign", 0.3, 0.0, extensions={"KHR_materials_unlit": {}}),
        Mat(
            "car paint",
            0.6,
            1.0,
            extensions={
                "KHR_materials_clearcoat": {"clearcoatFactor": 1.0, "clearcoatRoughnessFactor": 0.0}
            },
        ),
        Mat(
            "old",
            extensions={
                "KHR_materials_pbrSpecularGlossiness": {
                    "glossinessFactor": 0.75,
                    "diffuseFactor": [0, 0, 0, 1],
                }
            },
        ),
    ]
    needs = analyse_scene(build_scene(tmp_path / "s.gltf", mats))
    assert needs.roughness == ((0.0, 0.0), (0.25, 0.25), (0.6, 0.6))
    assert needs.diffuse is False  # the unlit sign is not lit at all
    assert _levels(needs) == [0.0, 0.25, 0.5, 0.75]


def test_unreadable_texture_counts_as_its_full_range(tmp_path):
    bogus = tmp_path / "bogus.png"
    bogus.write_bytes(b"not a png")
    needs = analyse_scene(build_scene(tmp_path / "s.glb", [Mat("m", 0.5, 1.0, texture=bogus)]))
    assert needs.roughness == ((0.0, 0.5),) and needs.diffuse is True
    assert any("full range" in note for note in needs.notes)


def test_bad_scene_file_is_bad_input(tmp_path):
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(SceneError) as info:
        analyse_scene(bad)
    assert info.value.exit_code == ExitCode.BAD_INPUT and "broken.glb" in str(info.value)
    with pytest.raises(SceneError):
        analyse_scene(tmp_path / "missing.gltf")


def test_plan_skips_levels_and_diffuse_and_says_why(tmp_path):
    """The decision on chain settings: what is kept, what is skipped, each with a reason."""
    needs = analyse_scene(build_scene(tmp_path / "s.glb", [Mat("chrome", 0.3, 1.0)]))
    narrowed, skipped = plan(chain_settings(), needs)
    assert narrowed.roughness == (0.25, 0.5)
    assert narrowed.outputs == ("chain",)
    whats = {s["what"]: s["why"] for s in skipped}
    assert set(whats) == {
        "irradiance",
        "sh",
        "chain level roughness 0",
        "chain level roughness 0.75",
        "chain level roughness 1",
    }
    assert "fully metallic" in whats["irradiance"]
    assert "0.3" in whats["chain level roughness 1"]
    assert "sh: no SAT" in whats["chain level roughness 0.75"]  # wide lobes read no SAT
    assert "a copy of the faces" in whats["chain level roughness 0"]
    decision = needs.decision(narrowed)
    assert [(lv["roughness"], lv["method"]) for lv in decision["chain_levels"]] == [
        (0.25, "sat"),
        (0.5, "sh"),
    ]
    assert decision["orders_read_by_chain"] == [2, 3]
    print(f"\nkept levels {narrowed.roughness} of {GRID}; skipped {len(skipped)}: {sorted(whats)}")


def test_plan_mirror_only_scene_keeps_one_level_that_reads_no_table(tmp_path):
    """Roughness 0 is a copy of the faces: the kept chain reads no SAT at all."""
    needs = analyse_scene(build_scene(tmp_path / "s.glb", [Mat("mirror", 0.0, 1.0)]))
    narrowed, _ = plan(chain_settings(), needs)
    assert narrowed.roughness == (0.0,)
    assert needs.decision(narrowed)["orders_read_by_chain"] == []


def test_plan_no_lit_material_drops_the_chain(tmp_path):
    needs = analyse_scene(
        build_scene(tmp_path / "s.glb", [Mat("sign", extensions={"KHR_materials_unlit": {}})])
    )
    narrowed, skipped = plan(chain_settings(), needs)
    assert narrowed.outputs == ()
    assert {"chain", "layouts dual-paraboloid,cube", "irradiance", "sh"} <= {
        s["what"] for s in skipped
    }


def test_no_diffuse_flag_combines_with_a_scene(tmp_path):
    needs = analyse_scene(build_scene(tmp_path / "s.glb", [Mat("plastic", 0.5, 0.0)]))
    combined = needs.combine(scene.explicit_needs(no_diffuse=True))
    narrowed, skipped = plan(chain_settings(), combined)
    assert "irradiance" not in narrowed.outputs
    assert any(s["why"] == "--no-diffuse was given" for s in skipped)


@pytest.fixture
def builds(monkeypatch):
    """Counts the CPU backend's table builds in this process."""
    from satbake.sat.backends.cpu import CPUBackend

    count = {"build": 0}
    real = CPUBackend.build

    def build(self, image, plan):
        count["build"] += 1
        return real(self, image, plan)

    monkeypatch.setattr(CPUBackend, "build", build)
    return count


def test_scene_skipping_does_less_work_counted_in_backend_calls_and_levels(tmp_path, builds):
    """Brushed metal (r = 0.5, metallic): 1 of 5 levels, no irradiance, no SH, no tables."""
    settings = chain_settings(chain_layouts=("dual-paraboloid",))
    path = build_scene(tmp_path / "s.glb", [Mat("brushed", 0.5, 1.0)])
    bake(EXAMPLE_PROBE, tmp_path / "warm", settings=settings)  # compile the chain's kernels first
    builds["build"] = 0
    start = time.perf_counter()
    full = bake(EXAMPLE_PROBE, tmp_path / "full", settings=settings)
    t_full, full_builds = time.perf_counter() - start, builds["build"]
    builds["build"] = 0
    start = time.perf_counter()
    lean = bake(EXAMPLE_PROBE, tmp_path / "lean", settings=settings, needs=analyse_scene(path))
    t_lean, lean_builds = time.perf_counter() - start, builds["build"]
    roles = Counter(f["role"] for f in lean["files"])
    assert [e["roughness"] for e in full["prefilter"]["chain"]] == list(GRID)
    assert [e["roughness"] for e in lean["prefilter"]["chain"]] == [0.5]
    assert "irradiance" not in roles and "sh" not in roles
    # The one SAT level is 0.25 (0 is the face, 0.5-1 are sh levels): 2 faces x orders 2, 3;
    # the kept 0.5 level is SH + lights only and builds none.
    assert full_builds == 1 * 2 * 2 and lean_builds == 0, (full_builds, lean_builds)
    assert {s["what"] for s in lean["skipped"]} >= {"irradiance", "sh", "chain level roughness 1"}
    assert lean["scene"]["orders_read_by_chain"] == []
    print(
        f"\nfull bake: 5 levels + irradiance + SH, {full_builds} table builds, {t_full:.2f} s; "
        f"brushed-metal scene: 1 level, {lean_builds} table builds, {t_lean:.2f} s "
        f"({len(lean['skipped'])} skipped entries, {1 - t_lean / t_full:.0%} of the time saved)"
    )


def test_cli_scene_bake_records_the_decision(tmp_path, capsys):
    """`satbake bake --scene` end to end: the JSON summary carries the scene decision."""
    path = build_scene(tmp_path / "s.glb", [Mat("chrome", 0.3, 1.0)])
    start = time.perf_counter()
    code = main(
        [
            "bake",
            str(EXAMPLE_PROBE),
            "-o",
            str(tmp_path / "o"),
            "--face-size",
            "16",
            "--backend",
            "cpu",
            "--scene",
            str(path),
            "--json",
            "--jobs",
            "1",
            "--roughness",
            "0,0.25,0.5,0.75,1",
            "--outputs",
            "chain,irradiance,sh",
        ]
    )
    elapsed = time.perf_counter() - start
    summary = json.loads(capsys.readouterr().out)
    assert code == ExitCode.OK, summary
    assert summary["scene"]["roughness"] == [[0.3, 0.3]]
    assert summary["scene"]["diffuse"] is False
    manifest = read_manifest(tmp_path / "o" / "courtyard")
    assert manifest["settings"]["roughness"] == [0.25, 0.5]
    assert {s["what"] for s in manifest["skipped"]} >= {"irradiance", "sh"}
    print(f"\nscene bake {elapsed:.2f} s; scene decision {summary['scene']}")
