"""Models train in processes of their own, a few at a time (hms.learning.processes), to the same
bytes as one at a time; the stage's own process trains none of them."""

from __future__ import annotations

import hashlib
import os
import time

import pytest

from hms.learning.processes import run_in_processes


def _double(task: int, emit) -> int:
    emit(("seen", task))
    return 2 * task


def _pid(task: int, emit) -> int:
    return os.getpid()


def _fail_on_two(task: int, emit) -> int:
    if task == 2:
        raise ValueError("task 2 is bad")
    return task


def _die_on_one(task: int, emit) -> int:
    if task == 1:
        os._exit(3)  # as the kernel's OOM killer or a segfault would leave it: no exception
    return task


def test_tasks_run_in_fresh_processes_and_their_events_reach_the_parent():
    events = []
    assert run_in_processes([1, 2, 3], _double, 2, on_event=events.append) == {1: 2, 2: 4, 3: 6}
    assert sorted(events) == [("seen", 1), ("seen", 2), ("seen", 3)]
    pids = run_in_processes([1, 2, 3], _pid, 1)
    assert len(set(pids.values())) == 3 and os.getpid() not in pids.values()  # one process a task, none of them us
    assert run_in_processes([], _pid, 2) == {}


def test_a_failing_task_raises_its_own_error():
    with pytest.raises(ValueError, match="task 2 is bad"):
        run_in_processes([1, 2, 3], _fail_on_two, 1)


def test_a_process_that_dies_is_named():
    with pytest.raises(RuntimeError, match=r"training process died.*\b1\b"):
        run_in_processes([1], _die_on_one, 1, what="training")


def _digests(folder) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.suffix in (".json", ".pt", ".npz", ".npy") and not p.name.endswith(".stats.json")}


def test_one_process_at_a_time_gives_the_bytes_of_two(ci_run, ci_profile, runs_dir, tmp_path, monkeypatch):
    """ci_run trained every model two at a time (ci: 2 workers, 1 thread); here three of them,
    one of each kind (GloVe, MiniLM, a frozen backbone's feature pass), train again one at a time
    from nothing but the dataset: every model and cache file has the same bytes."""
    from hms.learning.stage import train_profile_models, training_processes
    from tests.conftest import copy_tree

    assert training_processes(ci_profile) == 2
    runs = tmp_path / "runs"
    for part in ("dataset", "renders", "objects"):
        copy_tree(runs_dir / "ci" / part, runs / "ci" / part)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    names = ("hms", "hms_minilm", "hms_frozen_efficientnet")
    t = ci_profile.training
    one = ci_profile.model_copy(update={"training": t.model_copy(update={
        "processes": 1, "models": {n: t.models[n] for n in names}})})
    assert training_processes(one) == 1
    records = train_profile_models(one)
    assert [r.name for r in records] == list(names) and not any(r.reused for r in records)
    mine, theirs = _digests(runs / "ci" / "models"), _digests(runs_dir / "ci" / "models")
    assert mine and all(mine[k] == theirs[k] for k in mine), [k for k in mine if mine[k] != theirs[k]]
    assert {k[: -len(".json")] for k in mine if k.endswith(".json") and not k.endswith(".files.json")} == set(names)
    mine, theirs = _digests(runs / "ci" / "features"), _digests(runs_dir / "ci" / "features")
    assert mine and all(mine[k] == theirs[k] for k in mine), [k for k in mine if mine[k] != theirs[k]]
    assert "crops_train.npy" in mine and "crops_test.npy" in mine


def test_a_models_own_seed_trains_it_beside_the_profiles_seed(ci_run, ci_profile, runs_dir, tmp_path, monkeypatch):
    """``training.models.<name>.seed``: the profile's seed again gives the profile's weights; another
    seed other weights, from the same data in the same run."""
    from hms.learning.stage import train_profile_models
    from tests.conftest import copy_tree

    runs = tmp_path / "runs"
    for part in ("dataset", "renders", "objects"):
        copy_tree(runs_dir / "ci" / part, runs / "ci" / part)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    t = ci_profile.training
    spec = t.models["hms_no_object_image"]
    models = {"same": spec.model_copy(update={"seed": t.seed}), "other": spec.model_copy(update={"seed": t.seed + 1})}
    seeded = ci_profile.model_copy(update={"training": t.model_copy(update={"models": models})})
    records = {r.name: r for r in train_profile_models(seeded)}
    mine, theirs = _digests(runs / "ci" / "models"), _digests(runs_dir / "ci" / "models")
    assert mine["same.pt"] == theirs["hms_no_object_image.pt"] and mine["other.pt"] != mine["same.pt"]
    assert records["other"].training["seed"] == t.seed + 1 and records["same"].training["seed"] == t.seed


def test_the_stage_process_trains_no_model(ci_run, ci_profile):
    """Every MLflow run of ci_run (materialised in this process) names another process as its trainer."""
    from hms.learning.stage import mlflow_uri
    from hms.learning.tracking import open_client

    client = open_client(mlflow_uri(ci_profile))
    exp = client.get_experiment_by_name(f"hms-{ci_profile.name}")
    runs = client.search_runs([exp.experiment_id])
    assert len(runs) >= len(ci_profile.training.models)
    pids = {r.data.tags["hms.pid"] for r in runs}
    assert str(os.getpid()) not in pids and len(pids) == len(runs)  # a fresh process per model


ORPHAN_SCRIPT = """
import os, sys, time
from hms.learning.processes import run_in_processes
from tests.test_training_processes import _sleep_long
run_in_processes([1], _sleep_long, 1, on_event=lambda e: print(e, flush=True))
"""


def _sleep_long(task: int, emit) -> int:
    emit(os.getpid())
    time.sleep(120)
    return task


def test_a_training_process_stops_when_its_parent_is_killed(tmp_path):
    """kill -9 of the stage's process (nothing can end the pool then): its child exits within a
    few seconds instead of training on unseen."""
    import signal
    import subprocess
    import sys

    from tests.conftest import _user_runs_root

    parent = subprocess.Popen([sys.executable, "-c", ORPHAN_SCRIPT], stdout=subprocess.PIPE, text=True,
                              cwd=_user_runs_root().parent)
    child = int(parent.stdout.readline())  # the task's process, reporting its pid
    assert child != parent.pid and _alive(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(timeout=10)
    deadline = time.monotonic() + 10
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(child), "the training process went on without its parent"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False
