"""Configuration: one Settings from defaults < config file < SATBAKE_* < command-line flags.

Guards against: a pipeline silently baking with defaults because a config key was misspelt, an
environment variable that loses to a file (or beats a flag), and a config found in the wrong
folder.
"""

from __future__ import annotations

import json

import pytest
from satbake_cli import main

from satbake.config import find_config_file, load_config, parse_size, read_config_file
from satbake.errors import ExitCode, SettingsError
from satbake.manifest import read_manifest
from satbake.settings import Settings
from tests.helpers.paths import EXAMPLE_PROBE, ROOT


def _write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_merge_order_defaults_file_env_cli(tmp_path):
    file = _write(
        tmp_path / "satbake.toml",
        'face_size = 64\norders = [1, 3]\nencoding = "paper"\n[pipeline]\njobs = 3\nsettle = 0.5\n',
    )
    env = {"SATBAKE_FACE_SIZE": "32", "SATBAKE_JOBS": "2", "SATBAKE_SANITIZE": "yes"}
    config = load_config(file, cli={"face_size": 16}, env=env)
    assert config.settings.face_size == 16  # cli beats env beats file
    assert config.settings.orders == (1, 3)  # file
    assert config.settings.encoding == "paper"
    assert config.settings.sanitize is True  # env
    assert config.settings.padding is None  # default
    assert config.options.jobs == 2 and config.options.settle == 0.5
    assert config.origins == {
        "face_size": "cli",
        "orders": "file",
        "encoding": "file",
        "jobs": "env",
        "settle": "file",
        "sanitize": "env",
    }
    assert load_config(file, env={}).settings.face_size == 64


def test_discovery_satbake_toml_then_pyproject_and_stops_at_the_repository(tmp_path):
    repo = tmp_path / "repo"
    (repo / ".git").mkdir(parents=True)
    deep = repo / "assets" / "sky"
    deep.mkdir(parents=True)
    assert find_config_file(deep) is None
    _write(repo / "pyproject.toml", '[project]\nname = "x"\n')  # no [tool.satbake]: not a config
    assert find_config_file(deep) is None
    _write(repo / "pyproject.toml", "[tool.satbake]\nface_size = 128\n")
    assert find_config_file(deep) == repo / "pyproject.toml"
    _write(repo / "assets" / "satbake.toml", "face_size = 32\n")
    assert find_config_file(deep) == repo / "assets" / "satbake.toml"
    _write(tmp_path / "satbake.toml", "face_size = 8\n")  # above the repository: never read
    (repo / "assets" / "satbake.toml").unlink()
    assert load_config(start=deep, env={}).settings.face_size == 128


def test_pyproject_tool_table_with_pipeline_subtable(tmp_path):
    file = _write(
        tmp_path / "pyproject.toml",
        '[tool.satbake]\noutputs = ["sat"]\n[tool.satbake.pipeline]\ncache_dir = "build/cache"\n',
    )
    settings, options = read_config_file(file)
    assert settings == {"outputs": ("sat",)}
    assert options["cache_dir"] == str((tmp_path / "build" / "cache").resolve())


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("face_sise = 64\n", "unknown setting 'face_sise'"),
        ('face_size = "big"\n', "face_size: expected an integer"),
        ("orders = 2\n", "orders: expected a list"),
        ("[pipeline]\njobz = 2\n", "unknown setting 'jobz'"),
        ("face_size = \n", "not valid TOML"),
        ("orders = [4]\n", "orders must be a non-empty subset"),
        ('quality = "fast"\n', "quality must be one of default, draft"),
    ],
)
def test_bad_config_names_the_file_and_the_key(tmp_path, text, message):
    file = _write(tmp_path / "satbake.toml", text)
    with pytest.raises(SettingsError) as info:
        load_config(file, env={})
    assert message in str(info.value) and "satbake.toml" in str(info.value), str(info.value)


def test_environment_values_are_typed(tmp_path):
    env = {
        "SATBAKE_ORDERS": "3,1",
        "SATBAKE_FACE_SIZE": "auto",
        "SATBAKE_MAX_MEMORY": "512M",
        "SATBAKE_ROTATE": "90",
        "SATBAKE_POLL": "true",
        "SATBAKE_FAULT_SLOW": "1",  # test hooks and other SATBAKE_* names are not settings
        "SATBAKE_WORKER_HOOK": "tests.helpers.faults:install",
        "SATBAKE": "/usr/bin/satbake",
    }
    config = load_config(env=env, discover=False)
    assert config.settings.orders == (1, 3) and config.settings.face_size is None
    assert config.settings.max_memory == 512 << 20 and config.settings.rotate == 90.0
    assert config.options.poll is True
    with pytest.raises(SettingsError, match="environment"):
        load_config(env={"SATBAKE_FACE_SIZE": "many"}, discover=False)
    assert parse_size("4G") == 4 << 30 and parse_size(1024) == 1024


def test_config_chosen_by_environment_variable(tmp_path):
    file = _write(tmp_path / "elsewhere.toml", "face_size = 48\n")
    assert load_config(env={"SATBAKE_CONFIG": str(file)}).settings.face_size == 48
    assert load_config(env={}, discover=False).settings == Settings()


def test_example_config_is_valid():
    config = load_config(ROOT / "examples" / "satbake.toml", env={})
    assert config.file is not None and config.settings.face_size


def test_cli_reads_the_config_of_the_working_directory(tmp_path, monkeypatch, capsys):
    """`satbake bake` in a folder with satbake.toml: file values, flags on top, --no-config."""
    _write(tmp_path / "satbake.toml", 'face_size = 16\nbackend = "cpu"\norders = [1]\n')
    (tmp_path / ".git").mkdir()
    monkeypatch.chdir(tmp_path)
    assert main(["bake", str(EXAMPLE_PROBE), "-o", "out", "-q", "--jobs", "1"]) == ExitCode.OK
    manifest = read_manifest(tmp_path / "out" / "courtyard")
    assert manifest["face_size"] == 16 and manifest["settings"]["orders"] == [1]
    args = ["bake", str(EXAMPLE_PROBE), "-o", "out2", "-q", "--jobs", "1", "--orders", "1,2"]
    assert main(args) == ExitCode.OK
    assert read_manifest(tmp_path / "out2" / "courtyard")["settings"]["orders"] == [1, 2]
    monkeypatch.setenv("SATBAKE_FACE_SIZE", "24")
    assert main(["bake", str(EXAMPLE_PROBE), "-o", "out3", "-q", "--jobs", "1"]) == ExitCode.OK
    assert read_manifest(tmp_path / "out3" / "courtyard")["face_size"] == 24
    monkeypatch.delenv("SATBAKE_FACE_SIZE")
    _write(tmp_path / "satbake.toml", "face_size = 0\n")
    assert main(["bake", str(EXAMPLE_PROBE), "-o", "out4", "--json"]) == ExitCode.USAGE
    assert "satbake.toml" in capsys.readouterr().err
    code = main(
        [
            "bake",
            str(EXAMPLE_PROBE),
            "-o",
            "out4",
            "--json",
            "--no-config",
            "--face-size",
            "16",
            "--backend",
            "cpu",
        ]
    )
    assert code == ExitCode.OK
    assert json.loads(capsys.readouterr().out)["results"][0]["ok"]


def test_light_names_repeat_their_owners():
    """satbake.settings / satbake.config name, without importing numpy or the compiled kernels
    (tests/service/test_batch.py), things their heavier users define: each must match."""
    from satbake import config, settings
    from satbake.pipeline import cache
    from satbake.sat import backends

    assert ("auto", *backends.REGISTRY) == settings.BACKEND_NAMES
    assert cache.CACHE_DIRNAME == config.CACHE_DIRNAME


def test_quarantine_after_from_a_file_the_environment_or_the_flag(tmp_path, capsys):
    """The daemon's hold window (docs/decisions.md 30) is a pipeline option like ``settle``."""
    file = _write(tmp_path / "satbake.toml", "[pipeline]\nquarantine_after = 30\n")
    assert load_config(file, env={}).options.quarantine_after == 30.0
    env = {"SATBAKE_QUARANTINE_AFTER": "12.5"}
    assert load_config(file, env=env).options.quarantine_after == 12.5
    assert load_config(None, env={}).options.quarantine_after is None  # max(5 x settle, 10)
    with pytest.raises(SettingsError, match="quarantine_after"):
        load_config(None, env={"SATBAKE_QUARANTINE_AFTER": "-1"})
    inbox, out = tmp_path / "in", tmp_path / "out"
    inbox.mkdir()
    code = main(["watch", str(inbox), "-o", str(out), "--once", "--quarantine-after", "-1"])
    assert code == ExitCode.USAGE
    assert "quarantine_after" in capsys.readouterr().err
