"""Nothing written outside ``runs/``: a private home for the viewers and servers ``hms`` starts,
hms's own caches inside ``runs/``, and every tool's telemetry off.

Every viewer or server ``hms`` starts (Rerun's viewer, MLflow's server, ``dagster dev``) runs with
``HOME`` and the XDG base directories in the profile's private home ``runs/<profile>/.home/``
(:func:`child_env`): what such a tool keeps for its user (Rerun's analytics id and queue, Dagster's
``~/.dagster``, MLflow's installation id, a viewer's window state) goes there, never into the
user's home. A ``.home`` is not a profile name (a profile name starts with a letter or digit),
so it cannot clash with a profile's outputs.

Telemetry, as each tool decides it:

- **Rerun** (0.41, its ``re_analytics`` crate) reads no ``RERUN_ANALYTICS`` variable. Analytics are
  off when the variable ``CI`` is set (unless ``FORCE_RERUN_ANALYTICS`` is), else when its config
  file ``$XDG_CONFIG_HOME/rerun/analytics.json`` (``~/.config/rerun/``; what ``rerun analytics
  disable`` writes) says ``"analytics_enabled": false``. Otherwise its first start prints the
  "Welcome to Rerun!" analytics banner, writes that file with analytics on and queues events in
  ``$XDG_DATA_HOME/rerun/analytics/`` (``~/.local/share/rerun/``), sent to tel.rerun.io from the
  second session on. A config file it cannot read (a field missing) is overwritten with analytics
  on. :func:`rerun_env` does both: ``CI=1``, and the complete config file in the private home.
- **MLflow** (3.18): ``MLFLOW_DISABLE_TELEMETRY=true`` or ``DO_NOT_TRACK=true``
  (``mlflow/telemetry/utils.py``; ``MLFLOW_ENABLE_TELEMETRY`` is not read).
- **Dagster**: ``telemetry: enabled: false`` in the instance's ``dagster.yaml`` (the profile
  instances have it); its user id would go to ``~/.dagster/.telemetry`` regardless of
  ``DAGSTER_HOME``, which the private ``HOME`` catches.

hms's own processes (``hms run``, its workers, the runs ``hms dev`` launches) keep ``HOME`` but put
their caches inside the profile's private home (:func:`keep_caches_inside`): matplotlib's font
cache (``MPLCONFIGDIR``, else ``~/.cache/matplotlib`` and ``~/.config/matplotlib``) and anything
under ``XDG_CACHE_HOME`` (torch's and Hugging Face's caches among them), and torch's compiler
cache (``TORCHINDUCTOR_CACHE_DIR``: ``import torch._dynamo`` creates its folder, by default
``$TMPDIR/torchinductor_<user>``, even when nothing is compiled).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from hms.core.paths import ProfilePaths

#: every telemetry switch of the tools hms runs or starts (see the module docstring)
TELEMETRY_OFF = {"MLFLOW_DISABLE_TELEMETRY": "true", "DO_NOT_TRACK": "true", "HF_HUB_DISABLE_TELEMETRY": "1"}
#: the XDG base directories, each under the private home
XDG_DIRS = {"XDG_CONFIG_HOME": ".config", "XDG_CACHE_HOME": ".cache", "XDG_DATA_HOME": ".local/share",
            "XDG_STATE_HOME": ".local/state"}


def private_home(profile_name: str) -> Path:
    """``runs/<profile>/.home/``: the home of the viewers and servers hms starts for the profile."""
    return ProfilePaths.of(profile_name).home


def tool_cache_dirs(home: Path) -> dict[str, str]:
    """The variables that put matplotlib's and torch's compiler caches under ``home`` (the ones
    ``XDG_CACHE_HOME`` does not cover)."""
    return {"MPLCONFIGDIR": str(home / ".config" / "matplotlib"),
            "TORCHINDUCTOR_CACHE_DIR": str(home / XDG_DIRS["XDG_CACHE_HOME"] / "torchinductor")}


def keep_caches_inside(profile_name: str) -> None:
    """This process and the ones it starts from now on (workers) put their caches in the profile's
    private home instead of the user's, and send no telemetry. Nothing is created here: each
    library creates its folder when it writes."""
    home = private_home(profile_name)
    os.environ["XDG_CACHE_HOME"] = str(home / XDG_DIRS["XDG_CACHE_HOME"])
    os.environ.update(tool_cache_dirs(home))
    os.environ.update(TELEMETRY_OFF)


def child_env(profile_name: str, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a viewer or server hms starts: ``base`` (default this process's) with
    ``HOME`` and every XDG base directory in the profile's private home (created), and telemetry
    off."""
    home = private_home(profile_name).resolve()
    env = dict(os.environ if base is None else base)
    env["HOME"] = str(home)
    for var, sub in XDG_DIRS.items():
        env[var] = str(home / sub)
        (home / sub).mkdir(parents=True, exist_ok=True)
    env.update(tool_cache_dirs(home))
    # a native window still reaches the user's display: X11's cookie is read from the real home
    # (XDG_RUNTIME_DIR, Wayland's socket, is left as it is: a session folder, not the home)
    user_home = (base or os.environ).get("HOME")
    if "XAUTHORITY" not in env and user_home and (Path(user_home) / ".Xauthority").is_file():
        env["XAUTHORITY"] = str(Path(user_home) / ".Xauthority")
    env.update(TELEMETRY_OFF)
    return env


def rerun_env(profile_name: str, base: dict[str, str] | None = None) -> dict[str, str]:
    """:func:`child_env` for Rerun's viewer, with its analytics off both ways: ``CI`` set, and its
    config file in the private home saying ``analytics_enabled: false``."""
    env = child_env(profile_name, base)
    env.pop("FORCE_RERUN_ANALYTICS", None)
    env["CI"] = env.get("CI") or "1"
    config = Path(env["XDG_CONFIG_HOME"]) / "rerun" / "analytics.json"
    data = Path(env["XDG_DATA_HOME"]) / "rerun" / "analytics"
    want = {"analytics_enabled": False, "analytics_id": "0" * 32, "metadata": {},
            "config_file_path": str(config), "data_dir_path": str(data)}
    try:
        current = json.loads(config.read_text())
    except (OSError, ValueError):
        current = None
    if current != want:
        config.parent.mkdir(parents=True, exist_ok=True)
        config.write_text(json.dumps(want))
    return env
