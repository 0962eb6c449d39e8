"""Two `hms run` of one profile at once: the second refuses (or waits with --wait), never interleaves."""

from __future__ import annotations

import fcntl
import os
import threading
import time


def _hold(runs, profile="ci"):
    d = runs / profile
    d.mkdir(parents=True, exist_ok=True)
    f = open(d / ".hms-run.lock", "a+")
    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    f.seek(0)
    f.truncate()
    f.write("424242\n")
    f.flush()
    return f


def test_a_second_run_of_a_profile_is_refused_naming_the_first(tmp_path, monkeypatch, capsys):
    from pipeline.cli import main

    runs = tmp_path / "runs"
    monkeypatch.setenv("HMS_RUNS", str(runs))
    monkeypatch.delenv("HMS_DAGSTER_HOME", raising=False)
    held = _hold(runs)
    try:
        assert main(["run", "--profile", "ci", "--select", "object_library", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "another hms run of profile ci is running (pid 424242)" in err and "--wait" in err
        assert not (runs / "ci" / "objects").exists()  # nothing written
    finally:
        held.close()


def test_wait_runs_after_the_first_ends(ci_run, runs_dir, tmp_path, monkeypatch, capsys):
    from pipeline.cli import main
    from tests.conftest import copy_tree

    runs = tmp_path / "runs"
    copy_tree(runs_dir / "ci" / "objects", runs / "ci" / "objects")  # the session's library: reused, not built again
    monkeypatch.setenv("HMS_RUNS", str(runs))
    monkeypatch.delenv("HMS_DAGSTER_HOME", raising=False)
    held = _hold(runs)
    released = []

    def release():
        time.sleep(1.5)
        released.append(time.monotonic())
        held.close()

    threading.Thread(target=release).start()
    assert main(["run", "--profile", "ci", "--select", "object_library", "--no-progress", "--wait"]) == 0
    err = capsys.readouterr().err
    assert "waiting for the running hms run of profile ci (pid 424242)" in err
    assert released and "materialised object_library" in err  # it ran, once the first had ended
    assert (runs / "ci" / ".hms-run.lock").read_text().strip() == str(os.getpid())
