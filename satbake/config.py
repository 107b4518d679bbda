"""Configuration files and environment: where a :class:`~satbake.settings.Settings` comes from.

Every front end (``satbake.bake``, ``satbake bake``, ``satbake watch``) builds one ``Settings``
(what changes the outputs) and one :class:`PipelineOptions` (how the work is run: jobs, cache,
daemon timings) by merging, later layers winning::

    defaults  <  config file  <  SATBAKE_* environment variables  <  command-line flags

Config file: ``--config FILE`` (or ``$SATBAKE_CONFIG``), else the first of ``satbake.toml`` or a
``pyproject.toml`` with a ``[tool.satbake]`` table found in the working directory or its parents
(the search stops at a folder holding ``.git``).  Top-level keys are ``Settings`` fields; the
``[pipeline]`` table (``[tool.satbake.pipeline]``) holds ``PipelineOptions`` fields.  Unknown keys
and wrongly typed values are a :class:`~satbake.errors.SettingsError` naming the file and key.
Relative paths (``cache_dir``, an ``ocio_config`` file) are relative to the config file.

Environment: ``SATBAKE_<FIELD>`` for any field of either object (``SATBAKE_FACE_SIZE=256``,
``SATBAKE_ORDERS=1,2``, ``SATBAKE_JOBS=4``); other ``SATBAKE_*`` names are ignored.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from satbake.errors import SettingsError
from satbake.settings import Settings

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 needs the tomli backport
    import tomli as tomllib

__all__ = [
    "CACHE_DIRNAME",
    "ENV_PREFIX",
    "Config",
    "PipelineOptions",
    "find_config_file",
    "load_config",
    "parse_cluster_address",
    "parse_size",
    "plan_cache_bytes",
    "read_config_file",
]

ENV_PREFIX = "SATBAKE_"
CONFIG_FILE = "satbake.toml"
# The content cache's folder under OUT by default (satbake.pipeline.cache).
CACHE_DIRNAME = ".satbake-cache"
PYPROJECT = "pyproject.toml"
_NONE_WORDS = ("", "none", "auto", "null")
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")
_SIZE_UNITS = {"k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def plan_cache_bytes(env: Mapping[str, str] | None = None) -> int:
    """``$SATBAKE_PLAN_CACHE_MIB`` in bytes (0 when unset or negative); not an integer is a
    :class:`~satbake.errors.SettingsError`, raised when the environment is read, before any bake.

    The budget for probe-independent precomputations a long-lived process keeps: batch workers
    and the watch daemon bake many probes per process; what depends only on the geometry of a
    bake (where resampling reads the source: :mod:`satbake.source.resample`) is recorded once and
    replayed, bit-identically, within this many bytes (default 0: a one-probe process records
    nothing; :mod:`satbake.service.batch` workers use 256 MiB), least recently used dropped first.
    """
    value = (os.environ if env is None else env).get("SATBAKE_PLAN_CACHE_MIB", "0") or "0"
    try:
        mib = int(value)
    except ValueError:
        raise SettingsError(
            f"environment: SATBAKE_PLAN_CACHE_MIB must be an integer (MiB), not {value!r}"
        ) from None
    return max(0, mib) << 20


_ENV_CHECKS = {"PLAN_CACHE_MIB": plan_cache_bytes}  # SATBAKE_* names that are no field


@dataclass(frozen=True)
class PipelineOptions:
    """How work is run; none of these change an output byte (so none is in a cache key).

    ``jobs`` None: one worker per CPU.  ``cache_dir`` None: ``OUT/.satbake-cache``.  ``settle``,
    ``poll_interval``, ``retry_delay`` in seconds (``satbake watch``); ``grace`` is how long a
    stopping daemon lets running bakes finish before abandoning them; ``quarantine_after`` how
    long a file that fails to read must have stayed unchanged before it is quarantined (None:
    ``max(5 x settle, 10)``; a writer that pauses is waited for that long).  ``cluster``:
    ``tcp://HOST:PORT`` of a Dask scheduler or ``local:N`` (satbake.service.cluster; None: bake
    here).  ``satbake watch`` adds the switches only the daemon has
    (``satbake.service.watch.WatchOptions``, a subclass).
    """

    jobs: int | None = None
    cache: bool = True
    cache_dir: str | None = None
    settle: float = 2.0
    poll: bool = False
    poll_interval: float = 1.0
    retry_delay: float = 5.0
    max_attempts: int = 5
    grace: float = 5.0
    quarantine_after: float | None = None
    cluster: str | None = None

    def __post_init__(self) -> None:
        if self.cluster is not None:
            parse_cluster_address(self.cluster)  # a SettingsError naming the value
        if self.jobs is not None and self.jobs < 1:
            raise SettingsError(f"jobs must be >= 1, not {self.jobs}")
        for name in ("settle", "poll_interval", "retry_delay", "grace"):
            if getattr(self, name) < 0:
                raise SettingsError(f"{name} must be >= 0, not {getattr(self, name)}")
        if self.max_attempts < 1:
            raise SettingsError(f"max_attempts must be >= 1, not {self.max_attempts}")
        if self.quarantine_after is not None and not self.quarantine_after >= 0:
            raise SettingsError(f"quarantine_after must be >= 0, not {self.quarantine_after}")


@dataclass(frozen=True)
class Config:
    """The merged result: settings, options, the file used and where each value came from."""

    settings: Settings
    options: PipelineOptions
    file: Path | None = None
    origins: Mapping[str, str] = field(default_factory=dict)  # field -> file | env | cli


_CLUSTER_SCHEMES = ("tcp", "tls", "ucx", "inproc", "ws", "wss")


def parse_cluster_address(text: str) -> tuple[str, int]:
    """``("local", N)`` for ``local:N``, ``(address, 0)`` for a Dask scheduler's address
    (``tcp://HOST:PORT``...); else a :class:`SettingsError` (satbake.service.cluster; no Dask
    here)."""
    value = text.strip()
    scheme, sep, rest = value.partition(":")
    if scheme == "local" and sep and rest.isdigit() and rest.isascii():
        if int(rest) < 1:
            raise SettingsError(f"cluster {text!r}: local:N needs N >= 1 worker")
        return "local", int(rest)
    if scheme in _CLUSTER_SCHEMES and rest.startswith("//") and len(rest) > 2:
        return value, 0
    raise SettingsError(f"cluster {text!r}: expected tcp://HOST:PORT of a scheduler or local:N")


def parse_size(text: str | int) -> int:
    """Bytes from ``4G``, ``512M``, ``64k`` or a plain integer."""
    if isinstance(text, int) and not isinstance(text, bool):
        return text
    value = str(text).strip()
    try:
        if value and value[-1].lower() in _SIZE_UNITS:
            return int(float(value[:-1]) * _SIZE_UNITS[value[-1].lower()])
        return int(value)
    except ValueError:
        raise SettingsError(f"expected a size like 512M or 4G, not {text!r}") from None


def find_config_file(start: Path | None = None) -> Path | None:
    """``satbake.toml``, or a ``pyproject.toml`` with ``[tool.satbake]``, in start or a parent."""
    folder = (start or Path.cwd()).resolve()
    for directory in (folder, *folder.parents):
        candidate = directory / CONFIG_FILE
        if candidate.is_file():
            return candidate
        pyproject = directory / PYPROJECT
        if pyproject.is_file() and "satbake" in _load_toml(pyproject).get("tool", {}):
            return pyproject
        if (directory / ".git").exists():
            return None
    return None


def read_config_file(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(settings mapping, pipeline mapping) of a config file, typed and paths resolved."""
    path = Path(path)
    if not path.is_file():
        raise SettingsError(f"{path}: config file not found")
    data = _load_toml(path)
    if path.name == PYPROJECT:
        data = data.get("tool", {}).get("satbake", {})
    data = dict(data)
    pipeline = data.pop("pipeline", {})
    if not isinstance(pipeline, dict):
        raise SettingsError(f"{path}: [pipeline] must be a table")
    where = str(path)
    settings = _typed(Settings, data, where, from_text=False)
    options = _typed(PipelineOptions, pipeline, where, from_text=False)
    base = path.parent
    if options.get("cache_dir"):
        options["cache_dir"] = str((base / options["cache_dir"]).resolve())
    ocio = settings.get("ocio_config")
    if ocio and "://" not in ocio and (base / ocio).exists():
        settings["ocio_config"] = str((base / ocio).resolve())
    return settings, options


def env_values(env: Mapping[str, str] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(settings mapping, pipeline mapping) from ``SATBAKE_<FIELD>`` variables."""
    env = os.environ if env is None else env
    found: dict[str, dict[str, str]] = {"settings": {}, "options": {}}
    names = {f.name for f in dataclasses.fields(Settings)}
    option_names = {f.name for f in dataclasses.fields(PipelineOptions)}
    for key, value in env.items():
        if not key.startswith(ENV_PREFIX):
            continue
        name = key[len(ENV_PREFIX) :].lower()
        if name in names:
            found["settings"][name] = value
        elif name in option_names:
            found["options"][name] = value
    for name, check in _ENV_CHECKS.items():  # variables read outside Settings, checked here
        if ENV_PREFIX + name in env:
            check(env)
    return (
        _typed(Settings, found["settings"], "environment", from_text=True),
        _typed(PipelineOptions, found["options"], "environment", from_text=True),
    )


def load_config(
    path: str | Path | None = None,
    *,
    cli: Mapping[str, Any] | None = None,
    cli_options: Mapping[str, Any] | None = None,
    env: Mapping[str, str] | None = None,
    start: Path | None = None,
    discover: bool = True,
) -> Config:
    """Merge defaults < file < environment < ``cli`` into one :class:`Config`.

    ``path`` names the config file (else ``$SATBAKE_CONFIG``, else the search when ``discover``);
    ``cli`` and ``cli_options`` hold only the values given on the command line (or API keywords).
    """
    env = os.environ if env is None else env
    chosen = path or env.get(ENV_PREFIX + "CONFIG") or None
    file = Path(chosen) if chosen else (find_config_file(start) if discover else None)
    file_settings, file_options = read_config_file(file) if file else ({}, {})
    env_settings, env_options = env_values(env)
    merged: dict[str, Any] = {}
    merged_options: dict[str, Any] = {}
    origins: dict[str, str] = {}
    layers = (
        ("file", file_settings, file_options),
        ("env", env_settings, env_options),
        ("cli", dict(cli or {}), dict(cli_options or {})),
    )
    for origin, values, options in layers:
        merged.update(values)
        merged_options.update(options)
        origins.update(dict.fromkeys([*values, *options], origin))
    try:
        settings = Settings.from_mapping(merged)
        options_obj = PipelineOptions(**merged_options)
    except SettingsError as exc:
        raise SettingsError(f"{exc} (config file {file})" if file else str(exc)) from None
    return Config(settings, options_obj, file, origins)


# --- typing of raw values ------------------------------------------------------------------------


def _load_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # tomllib decodes the whole file first
        raise SettingsError(f"{path}: not valid TOML: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise SettingsError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _typed(cls: type, values: Mapping[str, Any], where: str, *, from_text: bool) -> dict[str, Any]:
    """Check names and convert each value to its field's type (text from the environment)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for name, value in values.items():
        if name not in hints:
            raise SettingsError(f"{where}: unknown setting {name!r}")
        try:
            out[name] = _convert(name, value, hints[name], from_text)
        except (TypeError, ValueError, SettingsError) as exc:
            raise SettingsError(f"{where}: {name}: {exc}") from None
    return out


def _convert(name: str, value: Any, hint: Any, from_text: bool) -> Any:
    args = typing.get_args(hint)
    optional = type(None) in args
    if optional:
        inner = [a for a in args if a is not type(None)]
        hint = inner[0] if len(inner) == 1 else hint
        if value is None or (from_text and str(value).strip().lower() in _NONE_WORDS):
            return None
    origin = typing.get_origin(hint) or hint
    if name == "max_memory":
        return parse_size(value)
    if origin is bool:
        if isinstance(value, bool):
            return value
        if from_text and str(value).strip().lower() in (*_TRUE, *_FALSE):
            return str(value).strip().lower() in _TRUE
        raise TypeError(f"expected true or false, not {value!r}")
    if origin in (int, float):
        if isinstance(value, bool):
            raise TypeError(f"expected a number, not {value!r}")
        if from_text or (origin is float and isinstance(value, int)):
            return origin(value)
        if not isinstance(value, origin):
            raise TypeError(
                f"expected {'an integer' if origin is int else 'a number'}, not {value!r}"
            )
        return value
    if origin is str:
        if not isinstance(value, str):
            raise TypeError(f"expected a string, not {value!r}")
        return value
    if origin is tuple:
        item = typing.get_args(hint)[0] if typing.get_args(hint) else str
        items = value.split(",") if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)):
            raise TypeError(f"expected a list, not {value!r}")
        return tuple(
            _convert(name, x.strip() if isinstance(x, str) else x, item, from_text)
            for x in items
            if not (isinstance(x, str) and not x.strip())
        )
    return value
