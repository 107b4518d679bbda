"""USD stages as scenes (``--scene stage.usda``): dome lights become the probes, bound materials
decide the chain levels and irradiance by the glTF path's rules (satbake.pipeline.scene).

Guards against: a dome texture resolved against the wrong layer, a variant ignored, a dome
turned the wrong way round (the sun in the wrong place in every engine), one texture baked
twice, levels or irradiance a material needs being skipped, and a broken stage leaving partial
output or a traceback instead of one line.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom  # the usd extra (requirements/dev.txt): never skipped
from satbake_cli import main

from satbake.errors import ExitCode
from satbake.formats.exr import read_exr_parts
from satbake.manifest import read_manifest
from satbake.pipeline.scene import levels_needed, plan
from satbake.pipeline.usd_scene import analyse_stage, dome_orientation
from satbake.settings import Settings
from satbake.source.probe import load_probe
from tests.helpers import usd_stages as us
from tests.helpers.paths import EXAMPLE_PROBE, ROOT

GRID = (0.0, 0.25, 0.5, 0.75, 1.0)
FIXTURE = ROOT / "tests" / "helpers" / "stages" / "shot.usda"
FAST = ["--face-size", "16", "--backend", "cpu", "--jobs", "1", "--roughness", "0,0.25,0.5,0.75,1"]
FAST += ["--outputs", "chain,irradiance,sh", "--chain-layouts", "dual-paraboloid"]


def chain_settings() -> Settings:
    return Settings(outputs=("chain", "irradiance", "sh"), levels=5, face_size=16, backend="cpu")


def bake(tmp_path, stage, *extra):
    code = main(["bake", "-o", str(tmp_path / "out"), "--scene", str(stage), *FAST, *extra])
    return code


@pytest.mark.parametrize(
    ("usd_rotate_y", "up", "pole_z", "world_dir"),
    [
        (0.0, "Y", False, (0.0, 0.0, 1.0)),  # UsdLux / OpenEXR: the image centre faces +Z
        (90.0, "Y", False, (1.0, 0.0, 0.0)),  # R_y(90) takes +Z to +X
        (0.0, "Z", True, (0.0, 0.0, 1.0)),  # Z pole: centre faces -Y, which is satbake's +Z
    ],
)
def test_dome_orientation_puts_the_image_centre_where_usd_does(
    tmp_path, usd_rotate_y, up, pole_z, world_dir
):
    """The texel at u = 0.5 lands, in satbake's frame, where UsdLux puts it."""
    a = np.radians(usd_rotate_y)
    world = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    rotate, flip = dome_orientation(world, up_axis=up, pole_z=pole_z)
    probe = load_probe(us.marker_exr(tmp_path / "m.exr"), "equirect", rotate=rotate, flip_x=flip)
    dirs = np.array([world_dir, (-world_dir[0], 0.0, -world_dir[2])], np.float64)
    bright, opposite = probe.lookup(dirs)[:, 0]
    assert bright > 10 and opposite < 1, (rotate, bright, opposite)


def test_a_tilted_dome_cannot_be_a_turn_about_up():
    tilted = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # R_x(90) on a Y-up stage
    assert dome_orientation(tilted) is None


def _two_domes_stage(tmp_path):
    sky = us.marker_exr(tmp_path / "tex" / "sky.exr")
    other = us.marker_exr(tmp_path / "tex" / "other.exr", u=0.25)
    st = us.stage(tmp_path / "shot.usda")
    us.dome(st, "/Lights/A", "tex/sky.exr", rotate_y=30)
    us.dome(st, "/Lights/B", "./tex/sky.exr", rotate_y=30)  # same file, same turn: once
    us.dome(st, "/Lights/C", "tex/other.exr", one=True)
    metal = us.preview(st, "/Looks/Chrome", roughness=0.3, metallic=1.0)
    us.mesh(st, "/World/Ball", metal)
    st.GetRootLayer().Save()
    return tmp_path / "shot.usda", sky, other


def test_several_dome_lights_and_one_texture_baked_once(tmp_path, capsys):
    stage, sky, other = _two_domes_stage(tmp_path)
    analysis = analyse_stage(stage)
    assert [(p.texture, p.prims) for p in analysis.probes] == [
        (str(sky), ("/Lights/A", "/Lights/B")),
        (str(other), ("/Lights/C",)),
    ]
    assert analysis.probes[0].rotate == pytest.approx(-150.0)  # 30 + 180
    code = bake(tmp_path, stage, "--json")
    summary = json.loads(capsys.readouterr().out)
    assert code == ExitCode.OK, summary
    assert summary["summary"]["probes"] == 2
    manifest = read_manifest(tmp_path / "out" / "sky")
    scene = manifest["scene"]
    assert [d["prim"] for d in scene["dome_lights"]] == ["/Lights/A", "/Lights/B"]
    light = scene["dome_lights"][0]
    assert (light["intensity"], light["exposure"], light["color"]) == (2.0, 1.0, [1, 0.5, 0.25])
    assert light["applied"] is False
    assert manifest["settings"]["rotate"] == pytest.approx(-150.0)
    assert manifest["settings"]["roughness"] == [0.25, 0.5]  # chrome 0.3
    assert scene["requested_by"] == {
        "chain level roughness 0.25": ["/Looks/Chrome (/World/Ball)"],
        "chain level roughness 0.5": ["/Looks/Chrome (/World/Ball)"],
    }
    assert {s["what"] for s in manifest["skipped"]} >= {"irradiance", "sh"}
    assert scene["stage"] == str(stage)


def test_apply_light_params_bakes_color_intensity_and_exposure_into_the_probe(tmp_path, capsys):
    """UsdLux: emitted radiance = color x intensity x 2^exposure: (1, 0.5, 0.25) x 2 x 2^1.
    Level 0 (a footprint average of the source) is linear in the radiance, so the applied bake's
    level 0 is the recorded bake's times the scale, to float32 rounding of the two products
    (2 ulp, 2.4e-7 relative)."""
    stage, _, _ = _two_domes_stage(tmp_path)
    analysis = analyse_stage(stage, apply_light_params=True)
    assert analysis.probes[0].radiance_scale == (4.0, 2.0, 1.0)
    assert bake(tmp_path / "recorded", stage) == ExitCode.OK
    assert bake(tmp_path / "applied", stage, "--apply-light-params", "--json") == ExitCode.OK
    capsys.readouterr()
    manifest = read_manifest(tmp_path / "applied" / "out" / "sky")
    assert manifest["settings"]["radiance_scale"] == [4.0, 2.0, 1.0]
    assert all(light["applied"] for light in manifest["scene"]["dome_lights"])
    recorded = read_manifest(tmp_path / "recorded" / "out" / "sky")
    assert recorded["settings"]["radiance_scale"] == [1.0, 1.0, 1.0]
    level0 = "chain_ggx_00_dp.exr"
    before = read_exr_parts(tmp_path / "recorded" / "out" / "sky" / level0)
    after = read_exr_parts(tmp_path / "applied" / "out" / "sky" / level0)
    for part, (data, _) in before.items():
        expected = data.astype(np.float64) * np.array([4.0, 2.0, 1.0])
        assert np.allclose(after[part][0], expected, rtol=2.4e-7, atol=0.0), part


def test_apply_light_params_without_a_usd_scene_is_a_usage_error(tmp_path, capsys):
    code = main(["bake", str(EXAMPLE_PROBE), "-o", str(tmp_path), "--apply-light-params"])
    assert code == ExitCode.USAGE and "--apply-light-params" in capsys.readouterr().err


def test_a_referenced_layer_resolves_its_textures_relative_to_itself(tmp_path):
    """The dome lives in assets/lights.usda, which says tex/sky.exr: assets/tex/sky.exr."""
    sky = us.marker_exr(tmp_path / "assets" / "tex" / "sky.exr")
    us.marker_exr(tmp_path / "tex" / "sky.exr", u=0.1)  # the wrong one, beside the root layer
    lights = us.stage(tmp_path / "assets" / "lights.usda")
    us.dome(lights, "/Rig/Sky", "tex/sky.exr")
    lights.SetDefaultPrim(lights.GetPrimAtPath("/Rig"))
    lights.GetRootLayer().Save()
    root = us.stage(tmp_path / "shot.usda")
    root.DefinePrim("/Env").GetReferences().AddReference("assets/lights.usda")
    root.GetRootLayer().Save()
    (probe,) = analyse_stage(tmp_path / "shot.usda").probes
    assert probe.texture == str(sky) and probe.prims == ("/Env/Sky",)
    assert probe.lights[0]["layer"].endswith("assets/lights.usda")


def test_a_variant_switches_the_dome_texture(tmp_path):
    day = us.marker_exr(tmp_path / "day.exr")
    night = us.marker_exr(tmp_path / "night.exr", u=0.75)
    st = us.stage(tmp_path / "shot.usda")
    env = st.DefinePrim("/Env")
    vset = env.GetVariantSets().AddVariantSet("lighting")
    for name, tex in (("day", "day.exr"), ("night", "night.exr")):
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            us.dome(st, "/Env/Sky", tex)
    vset.SetVariantSelection("day")
    st.GetRootLayer().Save()
    stage = tmp_path / "shot.usda"
    assert analyse_stage(stage).probes[0].texture == str(day)
    switched = analyse_stage(stage, variants=[("lighting", "night")])
    assert switched.probes[0].texture == str(night)
    assert switched.needs.summary()["variants"] == {"lighting": "night"}
    assert "variantSelection" not in stage.read_text().split("day")[-1]  # file untouched
    assert main(["info", "--scene", str(stage), "--variant", "lighting=dusk"]) == ExitCode.USAGE


def test_preview_surface_and_materialx_with_constant_and_textured_roughness(tmp_path):
    rough = us.grey_png(tmp_path / "tex" / "rough.png", 0.4, 0.6)
    st = us.stage(tmp_path / "shot.usda")
    us.dome(st, "/Sky", str(EXAMPLE_PROBE))
    us.mesh(st, "/A", us.preview(st, "/Looks/Plastic", roughness=0.0, metallic=0.0))
    us.mesh(st, "/B", us.preview(st, "/Looks/Worn", roughness="tex/rough.png", metallic=1.0))
    us.mesh(st, "/C", us.mtlx(st, "/Looks/Std", roughness=1.0, metalness=1.0))
    us.mesh(
        st,
        "/D",
        us.mtlx(st, "/Looks/Pbr", "tex/rough.png", 1.0, node="ND_open_pbr_surface_surfaceshader"),
    )
    st.GetRootLayer().Save()
    needs = analyse_stage(tmp_path / "shot.usda").needs
    lo, hi = round(round(0.4 * 255) / 255, 6), round(round(0.6 * 255) / 255, 6)
    assert needs.roughness == ((0.0, 0.0), (lo, hi), (1.0, 1.0)), (needs.roughness, needs.notes)
    assert needs.diffuse is True  # the plastic
    assert sorted(levels_needed(GRID, needs.roughness)) == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert rough.exists() and not needs.notes


def test_unbound_geometry_keeps_everything_and_a_texture_outside_is_not_read(tmp_path):
    outside = us.grey_png(tmp_path / "elsewhere" / "r.png", 0.5, 0.5)
    st = us.stage(tmp_path / "scene" / "shot.usda")
    us.mesh(st, "/Loose")
    us.mesh(st, "/Far", us.preview(st, "/Looks/Far", roughness=str(outside), metallic=1.0))
    st.GetRootLayer().Save()
    needs = analyse_stage(tmp_path / "scene" / "shot.usda").needs
    assert needs.roughness == ((0.0, 1.0),) and needs.diffuse is True
    assert any("outside the scene's folder" in n for n in needs.notes), needs.notes


def test_a_stage_with_no_diffuse_surface_bakes_no_irradiance(tmp_path):
    st = us.stage(tmp_path / "shot.usda")
    us.mesh(st, "/Ball", us.mtlx(st, "/Looks/Gold", roughness=0.5, metalness=1.0))
    st.GetRootLayer().Save()
    needs = analyse_stage(tmp_path / "shot.usda").needs
    narrowed, skipped = plan(chain_settings(), needs)
    assert needs.diffuse is False and "fully metallic" in needs.diffuse_reason
    assert narrowed.outputs == ("chain",) and narrowed.roughness == (0.5,)
    assert {s["what"] for s in skipped} >= {"irradiance", "sh"}


def test_the_fixture_bakes_with_no_probe_given(tmp_path, capsys):
    """tests/helpers/stages/shot.usda: the example probe through a relative asset path."""
    assert main(["info", "--scene", str(FIXTURE), "--json"]) == ExitCode.OK
    info = json.loads(capsys.readouterr().out)
    assert info["probes"][0]["texture"] == str(EXAMPLE_PROBE)
    assert info["probes"][0]["rotate"] == pytest.approx(-90.0)
    assert bake(tmp_path, FIXTURE) == ExitCode.OK
    manifest = read_manifest(tmp_path / "out" / "courtyard")
    assert manifest["settings"]["roughness"] == [0.5]
    assert manifest["scene"]["dome_lights"][0]["intensity"] == 1.5


def test_no_dome_light_and_no_probe_is_one_line_exit_3(tmp_path, capsys):
    st = us.stage(tmp_path / "shot.usda")
    us.mesh(st, "/Ball")
    st.GetRootLayer().Save()
    assert bake(tmp_path, tmp_path / "shot.usda") == ExitCode.BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no dome light" in err[0], err
    assert not (tmp_path / "out").exists()


def test_a_missing_dome_texture_names_the_prim_and_path_and_writes_nothing(tmp_path, capsys):
    st = us.stage(tmp_path / "shot.usda")
    us.dome(st, "/Lights/Sky", "textures/gone.exr")
    st.GetRootLayer().Save()
    assert bake(tmp_path, tmp_path / "shot.usda") == ExitCode.BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/Lights/Sky" in err[0] and "textures/gone.exr" in err[0], err
    assert not (tmp_path / "out").exists()


def test_without_pxr_the_error_says_install_the_usd_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pxr", None)
    assert bake(tmp_path, FIXTURE) == ExitCode.USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "satbake[usd]" in err[0], err


def test_z_up_domelight_1_on_the_scene_pole(tmp_path):
    us.marker_exr(tmp_path / "sky.exr")
    st = us.stage(tmp_path / "shot.usda", up_axis="Z")
    us.dome(st, "/Sky", "sky.exr", one=True)
    st.GetRootLayer().Save()
    (probe,) = analyse_stage(tmp_path / "shot.usda").probes
    assert probe.lights[0]["pole_axis"] == "Z" and probe.rotate == pytest.approx(180.0)
    assert UsdGeom.GetStageUpAxis(Usd.Stage.Open(str(tmp_path / "shot.usda"))) == "Z"
    assert Sdf.Layer.FindOrOpen(str(tmp_path / "shot.usda")) is not None
