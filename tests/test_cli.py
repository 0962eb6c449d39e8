"""The ``hms`` command line: help, errors, and a real run through the repository's Dagster instance."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pipeline.cli import main


def _parser_commands() -> set[str]:
    import argparse

    from pipeline.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_help_lists_every_command(capsys):
    """The commands `hms --help` lists (not its docstring) are the parser's, and the README's
    command list names exactly those."""
    import re
    from pathlib import Path

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    listing = capsys.readouterr().out.split("positional arguments:", 1)[1]
    listed = set(re.findall(r"^    ([a-z][\w-]*)\s{2,}\S", listing, re.M))
    assert listed == _parser_commands() and {"run", "dev", "profiles", "objects", "show-shelf"} <= listed
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = readme.split("## Commands", 1)[1].split("```", 2)[1]
    assert set(re.findall(r"^hms ([a-z][\w-]*)", block, re.M)) == listed


def test_unknown_profile_exits_2_with_the_reason(capsys):
    assert main(["run", "--profile", "nope"]) == 2
    assert "unknown profile 'nope'" in capsys.readouterr().err


def test_profiles_command_validates_all(capsys):
    assert main(["profiles"]) == 0
    out = capsys.readouterr().out
    assert "ci" in out and "paper" in out and "1000 train" in out


def test_objects_json(ci_library, capsys):
    assert main(["objects", "--profile", "ci", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == len(ci_library)
    assert {"id", "category", "description", "source", "status"} <= set(rows[0])
    assert {r["category"] for r in rows} == set(ci_library.by_category())


def test_hms_run_selection_through_the_console_script(ci_run, runs_dir, tmp_path):
    """`hms run` as a user types it; its runs go to the Dagster instance of HMS_DAGSTER_HOME (here a
    temporary one, so that tests leave the user's runs/dagster alone; by default the repository's)."""
    import os

    home = tmp_path / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    env = dict(os.environ, HMS_DAGSTER_HOME=str(home))
    env.pop("DAGSTER_HOME", None)
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--select", "storage_layouts", "--no-progress"],
        capture_output=True, text=True, timeout=300, env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (home / "history" / "runs.db").exists()  # the run is recorded in that instance
    assert "materialised storage_layouts" in proc.stderr
    assert f"hms run: done, outputs in {runs_dir.resolve() / 'ci'}/" in proc.stderr  # HMS_RUNS, not runs/ci
    assert "check storage_layouts:layouts_valid: passed" in proc.stderr


def test_bad_selection_is_named(capsys):
    assert main(["run", "--profile", "ci", "--select", "no_such_asset"]) == 2
    err = capsys.readouterr().err
    assert "--select 'no_such_asset'" in err and "storage_layouts" in err


def test_corrupt_file_gives_a_message_not_a_traceback(ci_library, capsys):
    path = ci_library.root / "library.json"
    good = path.read_bytes()
    try:
        path.write_text("{ not json")
        assert main(["objects", "--profile", "ci"]) == 2
        assert "is corrupt" in capsys.readouterr().err
    finally:
        path.write_bytes(good)


def test_each_profile_has_its_own_dagster_instance(monkeypatch, runs_dir):
    from hms.core.paths import dagster_home, instance_yaml, repo_root

    monkeypatch.delenv("HMS_DAGSTER_HOME", raising=False)
    assert dagster_home("ci") == runs_dir / "ci" / "dagster" and dagster_home("quick") == runs_dir / "quick" / "dagster"
    assert dagster_home() == repo_root() and (repo_root() / "dagster.yaml").exists()  # plain `dagster dev`
    text = instance_yaml(runs_dir / "ci" / "dagster")
    assert "runs/dagster" not in text and f"base_dir: {runs_dir / 'ci' / 'dagster'}" in text


@pytest.mark.parametrize("what, needle", [
    ("search", r"search: is a folder, not an episode: give an episode id or the path of one episode's \.rrd file; "
               r"it holds \d+ recording\(s\), e\.g\. episodes/\S+\.rrd \(`hms episodes --profile ci --logged` lists"),
    ("search/episodes.parquet", r"episodes\.parquet: not a Rerun recording \(\.rrd\): give an episode id or the path"),
    ("search/nothing.rrd", r"nothing\.rrd does not exist: give an episode id or the path of an existing \.rrd"),
])
def test_replay_of_a_folder_or_another_file_names_the_problem(ci_run, runs_dir, capsys, what, needle):
    """`hms replay runs/ci/search`: a folder is not "missing", it is not an episode."""
    import re

    assert main(["replay", "--profile", "ci", "--web", str(runs_dir / "ci" / what)]) == 2
    err = capsys.readouterr().err
    assert re.search(needle, err) and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
