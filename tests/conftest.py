"""Shared fixtures. Tests run the ``ci`` profile with outputs in a temporary ``HMS_RUNS``.

The whole ci pipeline is materialised once per session, in process, through Dagster
(``ci_run``); tests that need the data read it from there.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def runs_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("runs")
    old = os.environ.get("HMS_RUNS")
    os.environ["HMS_RUNS"] = str(d)  # inherited by worker processes
    yield d
    if old is None:
        os.environ.pop("HMS_RUNS", None)
    else:
        os.environ["HMS_RUNS"] = old


@pytest.fixture(scope="session")
def ci_profile(runs_dir):
    from hms.config import load_profile

    return load_profile("ci")


@pytest.fixture(scope="session")
def ci_run(ci_profile):
    """Materialise every asset of the ci profile (with its checks) in process."""
    from dagster import DagsterInstance, materialize

    from pipeline.definitions import ALL_ASSETS, ALL_CHECKS
    from pipeline.resources import HMSProfile

    with DagsterInstance.ephemeral() as instance:
        result = materialize(
            [*ALL_ASSETS, *ALL_CHECKS], instance=instance, resources={"hms": HMSProfile(profile="ci")}
        )
        yield result


@pytest.fixture(scope="session")
def ci_library(ci_run, ci_profile):
    from hms.objects.build import load_library

    return load_library(ci_profile)


@pytest.fixture
def profile_file(tmp_path):
    """Write a variant of the ci profile to a temporary file: ``profile_file(**yaml_overrides)``."""
    import yaml

    from hms.config import profiles_dir

    def make(name: str = "ci", edit=None) -> Path:
        data = yaml.safe_load((profiles_dir() / "ci.yaml").read_text())
        if edit:
            edit(data)
        data["name"] = name
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data))
        return path

    return make


def copy_tree(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst, dirs_exist_ok=True)


# --- the suite leaves the user's Dagster instances alone ------------------------------------

def _user_instances() -> dict[str, tuple[int, int]]:
    from hms.paths import repo_root

    runs = repo_root() / "runs"
    out = {}
    for d in [runs / "dagster", *sorted(runs.glob("*/dagster"))]:
        if d.is_dir():
            for f in d.rglob("*"):
                if f.is_file():
                    st = f.stat()
                    out[str(f)] = (st.st_size, st.st_mtime_ns)
    return out


def pytest_sessionstart(session):
    session.config._hms_user_instances = _user_instances()


def pytest_sessionfinish(session, exitstatus):
    before = getattr(session.config, "_hms_user_instances", None)
    if before is None:
        return
    after = _user_instances()
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    if changed:
        print(f"\nthe tests changed the user's Dagster instance(s) under runs/: {changed[:5]}", file=sys.stderr)
        session.exitstatus = 1
