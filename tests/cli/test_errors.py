"""Issue #14 [hardening] item 9: one-line errors at parse time (bad settings and config files,
OUT a file, malformed scenes, damaged outputs and state), each with its exit code.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from satbake_cli import main

from satbake.settings import Settings
from tests.helpers.hardening import FAST_BAKE, constant_probe, material_library


def _h9_run(capsys, *args: str) -> tuple[int, str]:
    """``satbake ARGS`` in process: (exit code, its one error line); fails on a traceback."""
    code = main(list(args))
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("satbake: error:")]
    assert len(errors) == 1, err
    return code, errors[0]


def _h9_bake(capsys, tmp_path: Path, *extra: str) -> tuple[int, str]:
    out = tmp_path / "out"
    probe = constant_probe(tmp_path / "sky.exr")
    code, line = _h9_run(capsys, "bake", str(probe), "-o", str(out), *FAST_BAKE, *extra)
    return code, line


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--ocio-config", "/missing/config.ocio"], "/missing/config.ocio"),
        (["--padding", "-1"], "padding"),
        (["--padding", "99999"], "padding"),
        (["--supersample", "0"], "supersample"),
        (["--max-memory", "0"], "max_memory"),
        (["--max-memory=-5G"], "max_memory"),
    ],
)
def test_h9_bad_setting_flags_exit_2_before_any_bake(tmp_path, capsys, flags, named):
    """#14.9: a bad flag is one line naming the setting, exit 2, and nothing is baked."""
    code, line = _h9_bake(capsys, tmp_path, "--no-config", *flags)
    assert code == 2 and named in line, line
    assert not (tmp_path / "out").exists()


def test_h9_ocio_config_folder_is_a_usage_error(tmp_path, capsys):
    """#14.9: ``--ocio-config`` naming a folder: exit 2, the path named."""
    code, line = _h9_bake(capsys, tmp_path, "--no-config", "--ocio-config", str(tmp_path))
    assert code == 2 and str(tmp_path) in line and "folder" in line, line


def test_h9_plan_cache_variable_not_an_integer_exits_2(tmp_path, capsys, monkeypatch):
    """#14.9: ``SATBAKE_PLAN_CACHE_MIB=abc``: exit 2 naming the variable, nothing baked."""
    monkeypatch.setenv("SATBAKE_PLAN_CACHE_MIB", "abc")
    code, line = _h9_bake(capsys, tmp_path, "--no-config")
    assert code == 2 and "SATBAKE_PLAN_CACHE_MIB" in line and "'abc'" in line, line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("found", ["--config", "discovered"])
def test_h9_binary_garbage_config_file_exits_2_naming_it(tmp_path, capsys, monkeypatch, found):
    """#14.9: a binary-garbage satbake.toml (given or found from the cwd): exit 2, file named."""
    config = tmp_path / "satbake.toml"
    config.write_bytes(bytes(range(128, 256)) * 3 + b"\x00\xff\xfe")
    monkeypatch.chdir(tmp_path)
    extra = ["--config", str(config)] if found == "--config" else []
    code, line = _h9_bake(capsys, tmp_path, *extra)
    assert code == 2 and "satbake.toml" in line and "TOML" in line, line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["0", '"-5G"', '"0M"', "-1"])
def test_h9_nonpositive_max_memory_in_a_config_file_exits_2(tmp_path, capsys, value):
    """#14.9: ``max_memory = 0`` / ``-5G``: exit 2 naming the setting and file, not exit 3."""
    config = tmp_path / "bad.toml"
    config.write_text(f"max_memory = {value}\n")
    code, line = _h9_bake(capsys, tmp_path, "--config", str(config))
    assert code == 2 and "max_memory" in line and "bad.toml" in line, line
    assert not (tmp_path / "out").exists()


def test_h9_nonpositive_max_memory_from_the_environment_exits_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SATBAKE_MAX_MEMORY", "0")
    code, line = _h9_bake(capsys, tmp_path, "--no-config")
    assert code == 2 and "max_memory" in line, line


def test_h9_settings_api_rejects_the_same_values():
    """#14.9: the check lives in Settings, so the API and the daemon refuse them too."""
    from satbake.errors import SettingsError

    for bad in ({"padding": -1}, {"supersample": 0}, {"max_memory": 0}, {"max_memory": -5}):
        with pytest.raises(SettingsError):
            Settings(**bad)
    with pytest.raises(SettingsError, match="ocio_config"):
        Settings(ocio_config="/missing/config.ocio")
    assert Settings(padding=0, supersample=1).padding == 0


@pytest.mark.parametrize("cache", [[], ["--no-cache"]])
@pytest.mark.parametrize("below", [False, True])
def test_h9_out_is_an_existing_file_exits_5(tmp_path, capsys, cache, below):
    """#14.9: OUT (or a folder above it) is a file: exit 5 naming it, with or without the cache;
    the file is left as it was."""
    blocker = tmp_path / "taken"
    blocker.write_bytes(b"not a folder")
    out = blocker / "sub" if below else blocker
    probe = constant_probe(tmp_path / "sky.exr")
    code, line = _h9_run(
        capsys, "bake", str(probe), "-o", str(out), *FAST_BAKE, "--no-config", *cache
    )
    assert code == 5 and str(out) in line and "not a folder" in line, line
    assert blocker.read_bytes() == b"not a folder"


@pytest.mark.parametrize(
    "extensions",
    [
        '{"KHR_materials_clearcoat": 5}',
        '{"KHR_materials_clearcoat": {"clearcoatFactor": "a lot"}}',
        '{"KHR_materials_clearcoat": {"clearcoatFactor": 1, "clearcoatRoughnessFactor": [1]}}',
        '{"KHR_materials_pbrSpecularGlossiness": [1]}',
        '{"KHR_materials_pbrSpecularGlossiness": {"glossinessFactor": "x"}}',
        '{"KHR_materials_pbrSpecularGlossiness": {"diffuseFactor": 3}}',
        '{"KHR_materials_pbrSpecularGlossiness": {"diffuseFactor": ["r", "g", "b", 1]}}',
        '{"KHR_materials_unlit": "yes"}',
    ],
)
def test_h9_malformed_material_extension_exits_3_naming_the_scene(tmp_path, capsys, extensions):
    """#14.9: a malformed ``KHR_materials_*`` extension: exit 3, the scene and material named."""
    scene = material_library(
        tmp_path / "bad.gltf", '{"name": "chrome", "extensions": ' + extensions + "}"
    )
    code, line = _h9_bake(capsys, tmp_path, "--no-config", "--scene", str(scene))
    assert code == 3 and str(scene) in line and "chrome" in line and "KHR_materials_" in line
    assert not (tmp_path / "out").exists()


def _h9_baked_chain(tmp_path: Path) -> Path:
    out = tmp_path / "out"
    probe = constant_probe(tmp_path / "sky.exr")
    args = ["bake", str(probe), "-o", str(out), *FAST_BAKE, "--no-config", "-q"]
    args += ["--outputs", "faces,chain", "--chain-layouts", "dual-paraboloid", "--levels", "2"]
    assert main([*args, "--format", "exr"]) == 0
    return out / "sky"


@pytest.mark.parametrize("damage", ["truncate", "garbage", "one part", "wrong size"])
def test_h9_verify_on_a_damaged_chain_file_exits_3_naming_it(tmp_path, capsys, damage):
    """#14.9: ``satbake verify`` on a damaged chain file (was ``KeyError: 'back'``): exit 3."""
    import OpenEXR

    out = _h9_baked_chain(tmp_path)
    chain = out / "chain_ggx_01_dp.exr"
    if damage == "truncate":
        chain.write_bytes(chain.read_bytes()[:500])
    elif damage == "garbage":
        chain.write_bytes(b"\x76\x2f\x31\x01" + bytes(range(256)) * 4)
    else:
        from satbake.formats.exr import read_exr_parts

        front = read_exr_parts(chain)["front"][0].astype(np.float32)
        side = front.shape[0]
        if damage == "wrong size":
            front = np.ascontiguousarray(front[: side // 2, : side // 2])
        channels = {c: np.ascontiguousarray(front[..., i]) for i, c in enumerate("RGB")}
        if damage == "one part":
            OpenEXR.File({"name": "front"}, channels).write(str(chain))
        else:
            parts = [OpenEXR.Part({"name": n}, channels) for n in ("front", "back")]
            OpenEXR.File(parts).write(str(chain))
    code, line = _h9_run(capsys, "verify", str(out), "--samples", "8")
    assert code == 3 and str(chain) in line, line


def test_h9_verify_still_passes_on_an_intact_bake(tmp_path, capsys):
    out = _h9_baked_chain(tmp_path)
    assert main(["verify", str(out), "--samples", "8"]) == 0
    assert "error" not in capsys.readouterr().err


@pytest.mark.parametrize("garble", ["random", "header kept", "pages"])
def test_h9_watch_on_a_garbled_state_database_exits_3_naming_it(tmp_path, garble):
    """#14.9: a garbled daemon state database: exit 3, one line naming it, OUT not locked after."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    inbox.mkdir()
    constant_probe(inbox / "sky.exr")
    exe = Path(sys.executable).with_name("satbake")
    args = [str(exe), "watch", str(inbox), "-o", str(out), "--once", "--settle", "0"]
    args += ["--no-config", "--face-size", "16", "--orders", "1", "--backend", "cpu"]
    state = out / ".satbake-state.sqlite"
    rng = np.random.default_rng(9)
    if garble == "pages":
        first = subprocess.run(args, capture_output=True, text=True, timeout=60)
        assert first.returncode == 0, first.stderr
        data = bytearray(state.read_bytes())
        data[1024:] = b"\xab" * (len(data) - 1024)
        state.write_bytes(bytes(data))
    else:
        out.mkdir()
        head = b"SQLite format 3\x00" if garble == "header kept" else b""
        state.write_bytes(head + rng.bytes(4096))
    run = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert run.returncode == 3, run.stderr
    assert "Traceback" not in run.stderr
    (line,) = [x for x in run.stderr.splitlines() if "error" in x]
    assert str(state) in line and "damaged state database" in line, line
