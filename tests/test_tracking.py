"""MLflow stores: a training killed with kill -9 does not leave its run RUNNING forever, and no
experiment of a store keeps its artifacts outside the store's folder (MLflow's "Default"
experiment would: ``<cwd>/mlruns/0``)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy's, inside MLflow's store

#: a training process as far as MLflow sees it: a run created, a metric logged, then killed
KILLED = """
import sys, time
from hms.learning.tracking import MlflowRun
run = MlflowRun(sys.argv[1], "hms-ci", "doomed")
run.log_metrics({"train/loss": 1.0}, 0)
run.flush()
print(run.run_id, flush=True)
time.sleep(600)
"""


def _uri(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'mlflow' / 'mlflow.db'}"


def _locations(uri: str) -> dict[str, str]:
    from mlflow.entities import ViewType
    from mlflow.tracking import MlflowClient

    return {e.name: e.artifact_location for e in MlflowClient(uri).search_experiments(view_type=ViewType.ALL)}


def test_a_run_killed_mid_training_is_marked_failed(tmp_path):
    from mlflow.tracking import MlflowClient

    from hms.learning.tracking import INTERRUPTED_TAG, MlflowRun, mark_interrupted_runs

    uri = _uri(tmp_path)
    proc = subprocess.Popen([sys.executable, "-c", KILLED, uri], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        killed = proc.stdout.readline().strip()
        assert killed, proc.stderr.read()[-3000:] if proc.poll() is not None else "no run id"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # kill -9: the run cannot end itself
        proc.wait(timeout=30)
    client = MlflowClient(uri)
    assert client.get_run(killed).info.status == "RUNNING"  # what a kill -9 leaves
    alive = MlflowRun(uri, "hms-ci", "alive")  # this process trains it: left alone
    other = MlflowRun(uri, "hms-other", "elsewhere")
    client.set_tag(other.run_id, "hms.pid", "1")  # another experiment: not this one's business
    assert mark_interrupted_runs(uri, "hms-ci") == [killed]
    run = client.get_run(killed)
    assert run.info.status == "FAILED" and run.data.tags[INTERRUPTED_TAG] == "true" and run.info.end_time
    assert client.get_run(alive.run_id).info.status == "RUNNING"
    assert client.get_run(other.run_id).info.status == "RUNNING"
    assert mark_interrupted_runs(uri, "hms-ci") == []  # once
    alive.end()
    assert client.get_run(alive.run_id).info.status == "FINISHED"


def test_a_reused_pid_is_not_the_training_process(tmp_path):
    """A run whose pid now belongs to another process (started later) is interrupted all the same."""
    from mlflow.tracking import MlflowClient

    from hms.learning.tracking import MlflowRun, mark_interrupted_runs

    uri = _uri(tmp_path)
    run = MlflowRun(uri, "hms-ci", "reused")
    client = MlflowClient(uri)
    client.set_tag(run.run_id, "hms.pid_start", "1")  # this pid, but a process started at another time
    assert mark_interrupted_runs(uri, "hms-ci") == [run.run_id]


def test_marking_a_missing_store_creates_nothing(tmp_path):
    from hms.learning.tracking import mark_interrupted_runs

    assert mark_interrupted_runs(_uri(tmp_path), "hms-ci") == []
    assert list(tmp_path.iterdir()) == []


def test_no_experiment_keeps_its_artifacts_outside_the_store(tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    from hms.learning.tracking import MlflowRun, confine_artifact_locations

    folder = (tmp_path / "mlflow").resolve()
    uri = _uri(tmp_path)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    run = MlflowRun(uri, "hms-ci", "first")
    run.log_artifact(Path(__file__))
    run.end()
    where = _locations(uri)
    assert set(where) == {"Default", "hms-ci"}, where
    assert where["Default"] == (folder / "artifacts" / "0").as_uri(), where  # not <cwd>/mlruns/0
    assert where["hms-ci"] == (folder / "artifacts").as_uri(), where
    assert list(cwd.iterdir()) == []

    # a store MLflow made itself (an older hms, MlflowClient alone): its Default experiment is moved in
    old = tmp_path / "old"
    old_uri = _uri(old)
    (old / "mlflow").mkdir(parents=True)
    MlflowClient(old_uri).search_experiments()
    assert _locations(old_uri)["Default"] == str(cwd / "mlruns" / "0")  # MLflow's default
    assert confine_artifact_locations(old_uri) == ["0"]
    assert _locations(old_uri)["Default"] == ((old / "mlflow").resolve() / "artifacts" / "0").as_uri()
    assert confine_artifact_locations(old_uri) == []

    # a copied store: its experiments pointed into the original's folder; new runs land in the copy
    copy = tmp_path / "copy"
    shutil.copytree(tmp_path / "mlflow", copy / "mlflow")
    copy_uri = _uri(copy)
    second = MlflowRun(copy_uri, "hms-ci", "second")
    second.log_artifact(Path(__file__))
    second.end()
    inside = (copy / "mlflow").resolve()
    assert all(Path(loc.removeprefix("file://")).is_relative_to(inside) for loc in _locations(copy_uri).values())
    assert MlflowClient(copy_uri).get_run(second.run_id).info.artifact_uri.startswith(inside.as_uri())
    assert list(cwd.iterdir()) == []


#: the training stage on a finished run (every model reused), as hms run's process calls it
STAGE = """
import sys
from hms.profiles import load_profile
from hms.learning.stage import train_profile_models
records = train_profile_models(load_profile("ci"))
print("all reused:", bool(records) and all(r.reused for r in records))
print("mlflow imported:", "mlflow" in sys.modules)
print("torch imported:", "torch" in sys.modules)
"""


def test_the_training_stage_marks_runs_a_kill_left_running(ci_run, ci_profile, runs_dir, tmp_path, monkeypatch):
    """train_profile_models (every model reused here) first marks the killed runs of its store, in
    a worker process: ``hms run``'s own process, which goes on to the search, never imports MLflow
    and its store (~180 MB it would keep), nor torch on the CPU (~120 MiB of its own)."""
    from mlflow.tracking import MlflowClient

    from hms.learning.stage import mlflow_uri

    runs = tmp_path / "runs"
    for part in ("dataset", "models", "mlflow", "features"):  # features: a missing cache is made again
        shutil.copytree(runs_dir / "ci" / part, runs / "ci" / part)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    uri = mlflow_uri(ci_profile)
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("hms-ci")
    killed = client.create_run(exp.experiment_id, run_name="killed", tags={"hms.host": socket.gethostname(), "hms.pid": "999999999"}).info.run_id
    done = subprocess.run([sys.executable, "-c", STAGE], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "HMS_RUNS": str(runs)})
    assert done.returncode == 0, done.stderr[-3000:]
    assert "all reused: True" in done.stdout and "mlflow imported: False" in done.stdout, done.stdout
    assert "torch imported: False" in done.stdout, done.stdout
    assert client.get_run(killed).info.status == "FAILED"
    inside = (runs / "ci" / "mlflow").resolve()
    assert all(Path(loc.removeprefix("file://")).is_relative_to(inside) for loc in _locations(uri).values())
