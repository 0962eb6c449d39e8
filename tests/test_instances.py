"""One Dagster instance per profile: a run of one profile never touches another's instance, and
the test suite never touches the user's (runs/ of the repository)."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.conftest import _suite_runs, _user_instances, copy_tree


def test_a_run_goes_to_its_profiles_instance_and_nowhere_else(ci_run, runs_dir, tmp_path):
    runs = tmp_path / "runs"
    copy_tree(runs_dir / "ci" / "objects", runs / "ci" / "objects")  # the session's library: reused, not built again
    before = _user_instances()
    env = {k: v for k, v in os.environ.items() if k not in ("HMS_DAGSTER_HOME", "DAGSTER_HOME")}
    env["HMS_RUNS"] = str(runs)
    quick_home = runs / "quick" / "dagster"
    quick_home.mkdir(parents=True)  # another profile's instance, already there
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--select", "object_library",
                           "--no-progress"], capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "materialised object_library" in proc.stderr
    home = runs / "ci" / "dagster"
    assert (home / "dagster.yaml").exists() and (home / "storage" / "history" / "runs.db").exists(), sorted(home.rglob("*"))
    assert str(home) in (home / "dagster.yaml").read_text()
    assert not any(quick_home.iterdir())  # the quick instance saw nothing of the ci run
    assert not _suite_runs(before, _user_instances())  # nothing of this run in the user's instances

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


def test_the_suites_runs_in_a_users_instance_are_found_and_the_users_own_are_not(tmp_path):
    """The session's check (conftest): a run the suite's processes write into a user's instance is
    found, whether it came from a test's subprocess or from this process; the user's own runs and
    writes meanwhile (a `hms run` from a shell, the UI touching the files) are not the suite's."""
    from hms.core.paths import instance_yaml

    user_runs = (tmp_path / "user_runs").resolve()  # stands in for the repository's runs/
    inst = user_runs / "ci" / "dagster"
    inst.mkdir(parents=True)
    (inst / "dagster.yaml").write_text(instance_yaml(inst))
    before = _user_instances(user_runs)
    base = {k: v for k, v in os.environ.items() if k not in ("HMS_DAGSTER_HOME", "DAGSTER_HOME")}
    # a run that fails at once still leaves its record (and tags) in the instance
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--select", "dataset_split", "--no-progress"]

    def run(env, shell=False):
        argv = ["sh", "-c", " ".join(cmd) + " & wait"] if shell else cmd  # shell: not a child of pytest
        proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert "hms run: FAILED" in proc.stderr, proc.stderr[-3000:]

    run(dict(base, HMS_RUNS=str(user_runs)), shell=True)  # the user's own, meanwhile
    for db in inst.rglob("*.db"):
        os.utime(db)  # what the user's open UI does all the time
    after = _user_instances(user_runs)
    assert len(after[str(inst)]) == 1 and _suite_runs(before, after, root=user_runs) == []

    run(dict(base, HMS_RUNS=str(tmp_path / "suite_runs"), HMS_DAGSTER_HOME=str(inst)))  # a leaked instance
    leaked = _suite_runs(before, _user_instances(user_runs), root=user_runs)
    assert len(leaked) == 1 and str(tmp_path / "suite_runs") in leaked[0], leaked
    run(dict(base, HMS_RUNS=str(user_runs)))  # a test's subprocess writing into the user's runs/ itself
    assert len(_suite_runs(before, _user_instances(user_runs), root=user_runs)) == 2


def test_the_suites_own_temporaries_go_into_its_folder(tmp_path_factory):
    """The tests' own processes keep their temporaries in the session's folder, as the processes
    they start do (conftest: ``TMPDIR``): `tempfile`'s, and with it torch's compiler cache folder
    (made by ``import torch._dynamo``) and an in-process Dask cluster's scratch space. pytest's
    basetemp asks `tempfile` for its folder before the conftest sets ``TMPDIR``, and `tempfile`
    keeps the first answer: the suite left /tmp/torchinductor_root and /tmp/dask-scratch-space
    behind (2026-12-22) until the conftest set `tempfile.tempdir` too."""
    import tempfile
    from pathlib import Path

    from torch._inductor.runtime.cache_dir_utils import default_cache_dir

    ours = tmp_path_factory.getbasetemp() / "tmp"
    assert Path(os.environ["TMPDIR"]) == ours
    assert Path(tempfile.gettempdir()) == ours, tempfile.gettempdir()
    if "TORCHINDUCTOR_CACHE_DIR" not in os.environ:  # a profile's run in this process sets its own (its home)
        assert Path(default_cache_dir()).parent == ours, default_cache_dir()
