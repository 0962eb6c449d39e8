"""The ``hms`` command line: help, errors, and a real run through the repository's Dagster instance."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pipeline.cli import main


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("run", "dev", "profiles", "objects"):
        assert cmd in out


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


def test_hms_run_selection_through_the_console_script(ci_run, runs_dir):
    """`hms run` as a user types it; its runs go to the repository's instance (runs/dagster)."""
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--select", "storage_layouts", "--no-progress"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "materialised storage_layouts" in proc.stderr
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
