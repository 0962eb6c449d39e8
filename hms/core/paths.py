"""Where the project's static inputs (``assets/``) and outputs (``runs/``) live.

The package is installed in editable mode from the repository, so the repository root is the
parent of the ``hms`` package (two folders above this module). ``HMS_ROOT`` overrides it (a copy of ``assets/`` elsewhere);
``HMS_RUNS`` moves the outputs (tests use a temporary directory), the profiles' Dagster instances
(``runs/<profile>/dagster``) with them; ``HMS_DAGSTER_HOME`` names one instance for every profile.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

#: a profile name is a plain file name: it names ``assets/profiles/<name>.yaml`` and ``runs/<name>/``
PROFILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
#: names under ``runs/`` that are not profiles' outputs
RESERVED_NAMES = frozenset({"dagster"})


def repo_root() -> Path:
    env = os.environ.get("HMS_ROOT")
    return Path(env).resolve() if env else Path(__file__).resolve().parents[2]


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
    return ProfilePaths.of(profile_name).dagster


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
        from hms.core.errors import ConfigError

        raise ConfigError(f"profile name {problem}")
    return out


@dataclass(frozen=True)
class ProfilePaths:
    """Every folder and index a profile's run writes, under ``runs/<profile>/`` (docs/DATA.md).

    The stages get it from their profile (``profile.paths``) instead of each joining folder names
    to :func:`profile_dir`: a folder is named once, here."""

    root: Path

    @classmethod
    def of(cls, profile_name: str) -> "ProfilePaths":
        return cls(profile_dir(profile_name))

    def stage(self, stage: str, split: str) -> Path:
        """A sharded stage's folder for a split: ``<stage>/<split>/`` (``layouts``, ``placements``,
        ``renders``, ``dataset``)."""
        return self.root / stage / split

    @property
    def objects(self) -> Path:  # the object library
        return self.root / "objects"

    @property
    def renders(self) -> Path:  # the layer files and previews, per split and house
        return self.root / "renders"

    @property
    def dataset(self) -> Path:  # the scene graphs of the split, with targets
        return self.root / "dataset"

    @property
    def dataset_index(self) -> Path:
        return self.dataset / "index.json"

    @property
    def features(self) -> Path:  # text vectors and pooled crop features
        return self.root / "features"

    @property
    def models(self) -> Path:  # checkpoints and their records
        return self.root / "models"

    @property
    def mlflow(self) -> Path:
        return self.root / "mlflow"

    @property
    def tables(self) -> Path:  # Tables I and II, Figure 4
        return self.root / "tables"

    @property
    def search(self) -> Path:  # the search shards
        return self.root / "search"

    @property
    def episodes(self) -> Path:  # the episode logs, per house
        return self.search / "episodes"

    @property
    def episode_index(self) -> Path:
        return self.search / "episodes.parquet"

    @property
    def home(self) -> Path:  # the private HOME of the viewers and servers hms starts
        return self.root / ".home"

    @property
    def dagster(self) -> Path:  # the profile's own Dagster instance
        return self.root / "dagster"
