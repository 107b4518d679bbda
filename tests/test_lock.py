"""The locked tool chain (requirements/, docs/install.md): what the README's commands install is
exactly what the lock files name, and the lock files agree with pyproject.toml and each other.

The lock files are made by ``bash scripts/lock.sh`` (pip-tools); these tests read them as text."""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

import pytest

from tests.helpers.paths import ROOT

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REQUIREMENTS = ROOT / "requirements"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)")


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(lock: str) -> dict[str, str]:
    """``{name: version}`` of a lock file; every pin must carry at least one hash."""
    text = (REQUIREMENTS / lock).read_text()
    found: dict[str, str] = {}
    for block in re.split(r"\n(?=\S)", text):
        match = PIN.match(block)
        if match:
            assert "--hash=sha256:" in block, f"{lock}: {match.group(1)} has no hash"
            found[canonical(match.group(1))] = match.group(2)
    return found


def requirement_name(spec: str) -> str:
    return canonical(re.split(r"[\s<>=!~;\[]", spec, maxsplit=1)[0])


PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def applies(spec: str) -> bool:
    """False for a requirement whose environment marker excludes this interpreter."""
    if ";" not in spec:
        return True
    from packaging.markers import Marker

    return Marker(spec.split(";", 1)[1]).evaluate()


def test_every_runtime_dependency_is_pinned_in_both_locks():
    user, dev = pins("user.txt"), pins("dev.txt")
    for spec in PYPROJECT["project"]["dependencies"]:
        if applies(spec):
            assert requirement_name(spec) in user, f"{spec} is not in requirements/user.txt"
    for spec in PYPROJECT["project"]["optional-dependencies"]["dev"]:
        assert requirement_name(spec) in dev, f"{spec} is not in requirements/dev.txt"


def test_the_developers_lock_has_the_users_versions():
    """dev.txt is compiled under the constraint of user.txt (requirements/dev.in)."""
    user, dev = pins("user.txt"), pins("dev.txt")
    assert {name: dev.get(name) for name in user} == user


def test_the_cluster_lock_is_the_users_plus_dask_at_the_developers_versions():
    """cluster.txt (satbake[cluster], setup.sh --cluster) is compiled under dev.txt's
    constraint (requirements/cluster.in): user.txt's versions, and Dask at the versions the
    developers test with; the dev extra holds the cluster extra."""
    user, dev, cluster = pins("user.txt"), pins("dev.txt"), pins("cluster.txt")
    assert {name: cluster.get(name) for name in user} == user
    assert {name: dev.get(name) for name in cluster} == cluster
    extras = PYPROJECT["project"]["optional-dependencies"]
    for spec in extras["cluster"]:
        assert requirement_name(spec) in cluster, f"{spec} is not in requirements/cluster.txt"
        assert spec in extras["dev"], f"the dev extra lacks the cluster extra's {spec}"
    assert "distributed" in cluster and "distributed" not in user  # users' default stays lean


def test_the_usd_lock_is_the_users_plus_usd_core_at_the_developers_version():
    """usd.txt (satbake[usd], setup.sh --usd) likewise: user.txt's versions, and usd-core at the
    version the developers test with; no index of its own."""
    user, dev, usd = pins("user.txt"), pins("dev.txt"), pins("usd.txt")
    assert {name: usd.get(name) for name in user} == user
    assert {name: dev.get(name) for name in usd} == usd
    assert "usd-core" in usd and "usd-core" in dev and "usd-core" not in user
    text = (REQUIREMENTS / "usd.txt").read_text()
    assert not re.search(r"https?://|--index-url|--extra-index-url|--find-links", text)


def test_build_requirements_are_the_locked_ones():
    """pyproject's [build-system] requires pins exact versions, the ones the lock installs for
    the no-isolation builds of scripts/setup.sh, wheel_check.sh and bench/first_run.py."""
    user = pins("user.txt")
    for spec in PYPROJECT["build-system"]["requires"]:
        name, _, version = spec.partition("==")
        assert version, f"[build-system] requires {spec!r} is not an exact pin"
        assert user.get(canonical(name)) == version, f"{spec} differs from requirements/user.txt"


def test_lock_files_name_no_index_or_host():
    for lock in ("user.txt", "dev.txt", "cluster.txt"):
        text = (REQUIREMENTS / lock).read_text()
        assert not re.search(r"https?://|--index-url|--extra-index-url|--find-links", text), lock


@pytest.mark.skipif(
    not (ROOT / ".venv").exists() or Path(sys.prefix).resolve() != (ROOT / ".venv").resolve(),
    reason="runs in the checkout's .venv, the one scripts/setup.sh --dev made",
)
def test_the_installed_packages_are_the_locked_ones():
    """The venv the test command runs in holds exactly requirements/dev.txt (and satbake)."""
    dev = pins("dev.txt")
    installed = {canonical(d.metadata["Name"]): d.version for d in metadata.distributions()}
    installed.pop("satbake", None)
    installed.pop("setuptools", None)  # the venv's own, which no command here uses
    assert installed == dev
