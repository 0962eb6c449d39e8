"""Where the project's static inputs (``assets/``) and outputs (``runs/``) live.

The package is installed in editable mode from the repository, so the repository root is the
parent of this package. ``HMS_ROOT`` overrides it (a copy of ``assets/`` elsewhere);
``HMS_RUNS`` moves the outputs (tests use a temporary directory), the profiles' Dagster instances
(``runs/<profile>/dagster``) with them; ``HMS_DAGSTER_HOME`` names one instance for every profile.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

#: a profile name is a plain file name: it names ``assets/profiles/<name>.yaml`` and ``runs/<name>/``
PROFILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
#: names under ``runs/`` that are not profiles' outputs
RESERVED_NAMES = frozenset({"dagster"})


def repo_root() -> Path:
    env = os.environ.get("HMS_ROOT")
    return Path(env).resolve() if env else Path(__file__).resolve().parents[1]


def assets_dir() -> Path:
    return repo_root() / "assets"


def runs_dir() -> Path:
    env = os.environ.get("HMS_RUNS")
    return Path(env).resolve() if env else repo_root() / "runs"


def dagster_home(profile_name: str | None = None) -> Path:
    """The directory of the Dagster instance (its ``dagster.yaml``) that ``hms run`` and ``hms dev``
    use for a profile: ``HMS_DAGSTER_HOME`` if set, else the profile's own instance
    ``runs/<profile>/dagster/`` (one instance per profile: another profile's materialisations never
    make this one's assets look stale). Without a profile: the repository root, whose
    ``dagster.yaml`` keeps a shared instance under ``runs/dagster`` (plain ``dagster dev``)."""
    env = os.environ.get("HMS_DAGSTER_HOME")
    if env:
        return Path(env).resolve()
    if profile_name is None:
        return repo_root()
    return profile_dir(profile_name) / "dagster"


def instance_yaml(home: Path) -> str:
    """The ``dagster.yaml`` of a profile's instance: the repository's, with its storage moved into
    ``home`` (absolute paths, so the instance works from any working directory)."""
    text = (repo_root() / "dagster.yaml").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    return (f"# A profile's own Dagster instance, written by hms from the repository's dagster.yaml:\n"
            f"# everything Dagster stores for this profile goes under {home}.\n"
            + body.replace("base_dir: runs/dagster", f"base_dir: {home}").lstrip("\n") + "\n")


def profile_name_problem(name: object) -> str | None:
    """Why ``name`` cannot be a profile name (None if it can): it must be a plain file name."""
    if not isinstance(name, str) or not PROFILE_NAME.fullmatch(name) or ".." in name:
        return (f"{name!r} is not a plain name: use letters, digits, '_', '.' and '-', starting with a "
                f"letter or digit, without '..' (outputs go to runs/<name>/)")
    if name in RESERVED_NAMES:
        return f"{name!r} is reserved (runs/{name}/ holds the Dagster instance): choose another name"
    return None


def profile_dir(profile_name: str) -> Path:
    """Everything a profile writes: ``runs/<profile>/``. Refuses a name that is not a plain name
    or would resolve outside the runs directory (a second guard behind the profile schema)."""
    root = runs_dir()
    problem = profile_name_problem(profile_name)
    out = root / str(profile_name)
    if problem is None and os.path.normpath(out.parent) != os.path.normpath(root):
        problem = f"{profile_name!r} resolves outside {root}"
    if problem:
        from hms.config import ConfigError

        raise ConfigError(f"profile name {problem}")
    return out
