"""The emitted runtime shader: compiled by real tools, its widths equal to the bake's.

Tools (a missing one FAILS these tests; ``scripts/setup.sh`` installs both Debian packages):
``glslangValidator`` (glslang-tools) compiles every emitted GLSL shader for OpenGL 4.5 and for
Vulkan 1.0 (SPIR-V); ``spirv-cross`` translates the SPIR-V to HLSL (shader model 5.0) and MSL
2.0, and the HLSL is compiled again by glslang's HLSL front end.  No Metal compiler exists on
Linux: the MSL is checked for its entry points only.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from satbake import _kernels as kernels
from satbake.errors import SettingsError
from satbake.manifest import read_manifest
from satbake.runtime import shader
from satbake.settings import SHADER_LANGUAGES
from tests.helpers import bakes, render
from tests.helpers import runtime_eval as runtime
from tests.helpers.paths import ROOT

U32 = 2.0**-24


def _require(tool: str) -> str:
    path = shutil.which(tool)
    assert path is not None, (
        f"{tool} is missing: scripts/setup.sh installs Debian's {shader.TOOL_PACKAGES[tool]}"
    )
    return path


def test_shader_tools_are_installed():
    """CI must have both tools: the shader tests fail rather than skip without them."""
    _require("glslangValidator")
    _require("spirv-cross")


@pytest.mark.parametrize("name", ["sunrise", "sunrise-paper"])
def test_emitted_shaders_compile_and_cross_compile(tmp_path, name):
    """GLSL for OpenGL 4.5 and Vulkan; HLSL and MSL from its SPIR-V; HLSL compiled again."""
    _require("glslangValidator")
    _require("spirv-cross")
    manifest = read_manifest(bakes.bake(name))
    entries = shader.emit(tmp_path, manifest, ("glsl", "hlsl", "msl"), validate=True)
    names = {e["path"] for e in entries}
    assert {
        "satbake_ibl.glsl",
        "satbake_example.frag",
        "satbake_ibl_entry.frag.hlsl",
        "satbake_ibl_entry.frag.msl",
        "satbake_example.frag.hlsl",
    } <= names
    for entry in entries:
        assert entry["role"] == "shader" and entry["language"] in SHADER_LANGUAGES
        assert (tmp_path / entry["path"]).is_file()
    hlsl = (tmp_path / "satbake_ibl_entry.frag.hlsl").read_text()
    msl = (tmp_path / "satbake_ibl_entry.frag.msl").read_text()
    texture = "Texture2DArray<uint4>" if name == "sunrise" else "Texture2DArray<float4>"
    assert "satbake_specular" in hlsl and texture in hlsl
    assert "fragment main0_out main0(" in msl and "satbake_specular" in msl
    # The shipped include, compiled standalone inside a minimal shader, for both targets.
    text = render.source(tmp_path, "include_only.frag")
    for target in ("opengl", "vulkan"):
        shader.compile_glsl(text, "frag", target, tmp_path, f"include_{target}")


def test_glslang_rejects_a_broken_shader(tmp_path):
    """The validation is real: a type error fails with the compiler's message."""
    from satbake.errors import OutputError

    _require("glslangValidator")
    bad = (render.GL_HARNESS / "broken.frag").read_text()
    with pytest.raises(OutputError, match="glslangValidator"):
        shader.compile_glsl(bad, "frag", "opengl", tmp_path, "bad")


def test_templates_without_a_manifest_and_errors(tmp_path, monkeypatch):
    """No manifest: GLSL templates that refuse to compile without the bake's defines; HLSL
    needs a manifest; a missing tool is a SettingsError naming the Debian package."""
    entries = shader.emit(tmp_path / "template", None, ("glsl",))
    text = (tmp_path / "template" / "satbake_ibl.glsl").read_text()
    assert "#error" in text and "SATBAKE_FACE_SIZE 512" not in text and "#include" not in text
    assert len(entries) == len(shader.SHADERS)
    with pytest.raises(SettingsError, match="manifest"):
        shader.emit(tmp_path / "x", None, ("hlsl",))
    with pytest.raises(SettingsError, match="language"):
        shader.emit(tmp_path / "x", None, ("wgsl",))
    manifest = read_manifest(bakes.bake("sunrise"))
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(SettingsError, match="glslang-tools"):
        shader.emit(tmp_path / "y", manifest, ("hlsl",))


def test_defines_are_the_manifests_values():
    """Face layout, encodings (offsets as two's-complement words, steps), grid and mixtures."""
    manifest = read_manifest(bakes.bake("sunrise"))
    spec = runtime.runtime_spec(manifest)
    d = shader.defines(spec)
    assert d["SATBAKE_FACE_SIZE"] == manifest["face_size"] == 256
    assert d["SATBAKE_PADDING"] == manifest["padding"]
    assert d["SATBAKE_TEXELS"] == manifest["texels"]
    assert d["SATBAKE_ENCODING_WRAP"] is True and d["SATBAKE_HAS_CHAIN"] is True
    numbers = [int(x.rstrip("u")) for x in re.findall(r"\d+u", str(d["SATBAKE_SAT_OFFSET_Q"]))]
    steps = [int(x) for x in re.findall(r"-?\d+", str(d["SATBAKE_SAT_STEP_LOG2"]))[1:]]
    for entry in manifest["files"]:
        if entry["role"] != "sat":
            continue
        face = ("front", "back").index(entry["face"])
        for c in range(3):
            index = (entry["order"] - 1) * 6 + 3 * face + c
            m = numbers[2 * index] | numbers[2 * index + 1] << 32
            assert m - (m >> 63 << 64) == entry["offset_q"][c]
            assert steps[index] == entry["step_log2"][c]
    mixture = spec.levels[-1]
    from satbake.prefilter.lobes import Lobe
    from satbake.prefilter.lobes import mixture as fit

    fitted = fit(Lobe("ggx", mixture.roughness))
    assert [c.width for c in mixture.components] == [c.width for c in fitted.components]
    assert [c.order for c in mixture.components] == [c.order for c in fitted.components]
    np.testing.assert_allclose([c.share for c in mixture.components], fitted.energy_shares())
    chain = manifest["settings"]["roughness"]
    assert f"float[{len(chain)}]" in str(d["SATBAKE_CHAIN_ROUGHNESS"])


def test_the_shaders_widths_are_the_bakes():
    """GLSL's rational width mapping (sat_width.glsl) against
    satbake.prefilter.chain.component_geometry and blend_widths, the functions the bake filters
    with, at 512 face radii (0 .. the seam band's edge) for every component of every level.

    Tolerances: T and the shift within 16 ulp of the float64 values (a few float32 operations,
    no trigonometry); the blended width w0 + frac (continuous, so a w0 that rounds across an
    integer still agrees) within 16 u (T + 1) x 2; the texel position error this implies is the
    16 u M of the render tests' bound."""
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    spec = runtime.runtime_spec(manifest)
    keep = render.upload(folder)
    prog = render.program(folder)
    comps = [c for level in spec.levels for c in level.components]
    n = spec.face_size
    edge = float(np.sqrt((1.0 + spec.seam_band) / (1.0 - spec.seam_band)))
    value, inputs = render.render(prog, (512, len(comps)), u_view=2, u_radius=edge)
    for row, comp in enumerate(comps):
        r0 = inputs[row, :, 0].astype(np.float64)
        texels, shift = runtime.texel_width(comp, r0, n)
        w0, frac = runtime.width_blend(comp.order, texels, spec.tables[comp.order].max_width)
        gpu = value[row].astype(np.float64)
        np.testing.assert_allclose(gpu[:, 0], texels, rtol=16 * U32, atol=1e-30)
        np.testing.assert_allclose(gpu[:, 1], shift, rtol=16 * U32, atol=16 * U32 * n)
        np.testing.assert_array_less(
            np.abs(gpu[:, 2] + gpu[:, 3] - (w0 + frac)), 32 * U32 * (texels + 1.0) + 1e-6
        )
    del keep


def test_kernels_resolve_the_runtime_includes():
    """The flattened runtime is one file: every include resolved once by satbake._kernels."""
    text = kernels.source("gl", "runtime/satbake_ibl.glsl")
    for name in ("satbake_face_st", "sb_add128", "satbake_blend_width"):
        assert text.count(f" {name}(") >= 1
    assert "#include" not in text


def test_cli_shader_command(tmp_path):
    """`satbake shader -o DIR --lang glsl,hlsl,msl --manifest M` writes and lists the files."""
    from satbake_cli import main

    folder = bakes.bake("sunrise")
    out = tmp_path / "shaders"
    code = main(
        [
            "shader",
            "-o",
            str(out),
            "--lang",
            "glsl,hlsl,msl",
            "--manifest",
            str(folder / "manifest.json"),
            "--json",
        ]
    )
    assert code == 0
    assert (out / "satbake_ibl.glsl").is_file() and (out / "satbake_ibl_entry.frag.msl").is_file()
    assert main(["shader", "-o", str(tmp_path / "t"), "--lang", "hlsl"]) == 2
    done = subprocess.run(
        [str(ROOT / ".venv" / "bin" / "satbake"), "shader", "-o", str(tmp_path / "g")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "g" / "satbake_ibl.glsl").is_file()


def test_bake_manifest_lists_the_shaders():
    """``--outputs shader`` in a bake: role "shader" entries with language, path and bindings."""
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    shaders = [e for e in manifest["files"] if e["role"] == "shader"]
    assert {e["path"] for e in shaders} == {name for _, name, _ in shader.SHADERS}
    (include,) = [e for e in shaders if e["stage"] == "include"]
    assert include["language"] == "glsl" and include["entry_points"]
    bindings = {b["name"]: b for b in include["bindings"]}
    assert bindings["satbake_sat3"]["format"] == "RGBA32UI"
    assert bindings["satbake_sat2"]["format"] == "RG32UI"
    assert json.dumps(manifest)  # JSON-clean
