"""Where the project's static inputs (``assets/``) and outputs (``runs/``) live.

The package is installed in editable mode from the repository, so the repository root is the
parent of this package. ``HMS_ROOT`` overrides it (a copy of ``assets/`` elsewhere);
``HMS_RUNS`` moves the outputs (tests use a temporary directory).
"""

from __future__ import annotations

import os
from pathlib import Path


def repo_root() -> Path:
    env = os.environ.get("HMS_ROOT")
    return Path(env).resolve() if env else Path(__file__).resolve().parents[1]


def assets_dir() -> Path:
    return repo_root() / "assets"


def runs_dir() -> Path:
    env = os.environ.get("HMS_RUNS")
    return Path(env).resolve() if env else repo_root() / "runs"


def profile_dir(profile_name: str) -> Path:
    """Everything a profile writes: ``runs/<profile>/``."""
    return runs_dir() / profile_name
