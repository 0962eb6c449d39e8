"""One Dagster instance per profile: a run of one profile never touches another's instance, and
the test suite never touches the user's (runs/ of the repository)."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.conftest import _user_instances


def test_a_run_goes_to_its_profiles_instance_and_nowhere_else(tmp_path):
    runs = tmp_path / "runs"
    before = _user_instances()
    env = {k: v for k, v in os.environ.items() if k not in ("HMS_DAGSTER_HOME", "DAGSTER_HOME")}
    env["HMS_RUNS"] = str(runs)
    quick_home = runs / "quick" / "dagster"
    quick_home.mkdir(parents=True)  # another profile's instance, already there
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--select", "object_library",
                           "--no-progress"], capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    home = runs / "ci" / "dagster"
    assert (home / "dagster.yaml").exists() and (home / "storage" / "history" / "runs.db").exists(), sorted(home.rglob("*"))
    assert str(home) in (home / "dagster.yaml").read_text()
    assert not any(quick_home.iterdir())  # the quick instance saw nothing of the ci run
    assert _user_instances() == before  # the user's instances are untouched

    from dagster import DagsterInstance

    with DagsterInstance.from_config(str(home)) as instance:
        runs_seen = instance.get_runs()
        assert len(runs_seen) == 1 and runs_seen[0].tags.get("hms/profile") == "ci"


def test_a_bad_dagster_home_is_named(tmp_path, monkeypatch, capsys):
    from pipeline.cli import main

    monkeypatch.setenv("HMS_RUNS", str(tmp_path / "runs"))
    monkeypatch.setenv("HMS_DAGSTER_HOME", str(tmp_path / "missing"))
    assert main(["run", "--profile", "ci", "--select", "object_library", "--no-progress"]) == 2
    assert "HMS_DAGSTER_HOME=" in capsys.readouterr().err
