"""Experiment tracking: every training run is an MLflow run in a local store.

The store is what the caller passes (e.g. ``sqlite:///runs/<profile>/mlflow/mlflow.db``); the
artifacts go beside the database (``.../mlflow/artifacts``) unless told otherwise, never into
the working directory (MLflow's default). That includes MLflow's "Default" experiment (id 0),
which MLflow creates in every new store with the artifact location ``./mlruns/0`` of the working
directory at the time: :func:`open_client` creates a new store with its artifact root in the
store's folder and moves any experiment whose location lies outside that folder (a store made by
an older version, or a copied store) into it. The client is used directly, not MLflow's global
"active run", so two trainings in one process cannot log into each other's run. Per-step
metrics are buffered and written in batches (one SQLite transaction per flush rather than per
value: 5000 steps x 3 metrics would otherwise cost about a minute).

A training killed with kill -9 cannot end its run: :func:`mark_interrupted_runs` (called when the
training stage starts) marks such runs failed. Each run carries the host, pid and process start
time of the process that trains it, so a run whose process is still alive is left alone.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

#: tag set on a run that :func:`mark_interrupted_runs` marked failed
INTERRUPTED_TAG = "hms.interrupted"
#: tags naming the process that trains a run
PROCESS_TAGS = ("hms.host", "hms.pid", "hms.pid_start")


def _sqlite_path(tracking_uri: str) -> Path | None:
    return Path(tracking_uri[len("sqlite:///"):]) if tracking_uri.startswith("sqlite:///") else None


def default_artifact_location(tracking_uri: str) -> str | None:
    """``sqlite:///dir/mlflow.db`` -> ``file:///dir/artifacts``; a file store keeps its own."""
    db = _sqlite_path(tracking_uri)
    return (db.resolve().parent / "artifacts").as_uri() if db is not None else None


def _local_path(location: str) -> Path | None:
    """The local path of an artifact location (a ``file:`` URI or a plain path), else None."""
    from urllib.parse import unquote, urlparse

    if location.startswith("file:"):
        return Path(unquote(urlparse(location).path))
    if "://" in location or ":" in location.split("/", 1)[0]:
        return None  # s3://, mlflow-artifacts:, ...: not a local folder
    return Path(location)


def confine_artifact_locations(tracking_uri: str) -> list[str]:
    """Give every experiment of a local SQLite store whose artifact location is outside the
    store's folder (MLflow's "Default" experiment: ``<cwd>/mlruns/0``) a location inside its
    ``artifacts`` folder; returns the ids of the experiments moved. Runs keep their own artifact
    URIs; only new runs follow the new location. Creates the store if it does not exist."""
    db = _sqlite_path(tracking_uri)
    if db is None:
        return []
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    from mlflow.store.tracking.dbmodels.models import SqlExperiment
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    db.parent.mkdir(parents=True, exist_ok=True)
    folder = db.resolve().parent
    root = default_artifact_location(tracking_uri)
    store = SqlAlchemyStore(tracking_uri, root)  # a new store's Default experiment: <root>/0
    moved = []
    with store.ManagedSessionMaker(read_only=False) as session:
        for exp in session.query(SqlExperiment).all():
            path = _local_path(exp.artifact_location or "")
            if path is None or not path.is_absolute() or not path.resolve().is_relative_to(folder):
                exp.artifact_location = f"{root}/{exp.experiment_id}"
                moved.append(str(exp.experiment_id))
    return moved


def open_client(tracking_uri: str):
    """An ``MlflowClient`` of the store, every experiment's artifacts inside the store's folder."""
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    from mlflow.tracking import MlflowClient

    confine_artifact_locations(tracking_uri)
    return MlflowClient(tracking_uri=tracking_uri)


def _start_time(pid: int) -> str:
    """The start time of a process (clock ticks since boot, Linux), '' where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


def _process_tags() -> dict[str, str]:
    return {"hms.host": socket.gethostname(), "hms.pid": str(os.getpid()), "hms.pid_start": _start_time(os.getpid())}


def _process_alive(tags: dict[str, str]) -> bool:
    """Whether the process a run's tags name is still running (on this host)."""
    pid = tags.get("hms.pid", "")
    if not pid.isdigit():
        return False  # a run from before the process tags: no training can still be writing it
    if tags.get("hms.host") != socket.gethostname():
        return True  # another machine's process: cannot be told, left alone
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    started = tags.get("hms.pid_start", "")
    return not started or _start_time(int(pid)) in ("", started)  # a reused pid is another process


def mark_interrupted_runs(tracking_uri: str, experiment: str) -> list[str]:
    """Mark FAILED (tagged ``hms.interrupted=true``) every RUNNING run of ``experiment`` whose
    training process is gone (killed with kill -9, a lost machine: it could not end its run);
    returns their ids. A store that does not exist yet is not created. Runs whose process is
    alive, or ran on another host, are left alone."""
    db = _sqlite_path(tracking_uri)
    if db is not None and not db.exists():
        return []
    client = open_client(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    marked, token = [], None
    while True:
        page = client.search_runs([exp.experiment_id], "attributes.status = 'RUNNING'", max_results=1000,
                                  page_token=token)
        for run in page:
            if _process_alive(run.data.tags):
                continue
            client.set_tag(run.info.run_id, INTERRUPTED_TAG, "true")
            client.set_terminated(run.info.run_id, status="FAILED")
            marked.append(run.info.run_id)
        token = page.token
        if not token:
            return marked


def ensure_experiment(tracking_uri: str, experiment: str) -> str:
    """The id of ``experiment`` in the store, created (with the store) if missing. Called once
    before training processes start, so that two of them never race to create the same store
    or experiment."""
    client = open_client(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is not None:
        return exp.experiment_id
    return client.create_experiment(experiment, artifact_location=default_artifact_location(tracking_uri))


def prepare_store(tracking_uri: str, experiment: str, create: bool) -> list[str]:
    """What the training stage does to the store before its processes start:
    :func:`mark_interrupted_runs`, then (``create``) :func:`ensure_experiment`; the ids marked.
    Run in a worker process (:func:`prepare_store_in_worker`), so that ``hms run``'s own process
    never imports MLflow and its store."""
    marked = mark_interrupted_runs(tracking_uri, experiment)
    if create:
        ensure_experiment(tracking_uri, experiment)
    return marked


def prepare_store_in_worker(tracking_uri: str, experiment: str, create: bool) -> list[str]:
    """:func:`prepare_store` in one process from the fork server, which has MLflow imported
    already: MLflow and its SQLAlchemy store add ~180 MB to the process that opens them
    (measured, 2026-12-21), which ``hms run``'s process would keep through the search."""
    from hms.core.forkserver import process_pool

    with process_pool(1) as pool:
        return pool.submit(prepare_store, tracking_uri, experiment, create).result()


class MlflowRun:
    """One MLflow run: params, buffered step metrics, final metrics, artifacts."""

    def __init__(self, tracking_uri: str, experiment: str, run_name: str, tags: dict | None = None,
                 artifact_location: str | None = None, flush_every: int = 200) -> None:
        self.client = open_client(tracking_uri)
        exp = self.client.get_experiment_by_name(experiment)
        if exp is None:
            exp_id = self.client.create_experiment(experiment,
                                                   artifact_location=artifact_location or default_artifact_location(tracking_uri))
        else:
            exp_id = exp.experiment_id
        self.run = self.client.create_run(exp_id, run_name=run_name, tags={**_process_tags(), **(tags or {})})
        self.run_id = self.run.info.run_id
        self.flush_every = flush_every
        self._pending: list = []

    def log_params(self, params: dict) -> None:
        from mlflow.entities import Param

        items = [Param(k, str(v)) for k, v in sorted(params.items())]
        for i in range(0, len(items), 100):  # MLflow's limit per batch
            self.client.log_batch(self.run_id, params=items[i : i + 100])

    def set_tags(self, tags: dict[str, str]) -> None:
        for k, v in tags.items():
            self.client.set_tag(self.run_id, k, v)

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        self._pending += [Metric(k, float(v), ts, step) for k, v in metrics.items()]
        if len(self._pending) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        while self._pending:
            chunk, self._pending = self._pending[:1000], self._pending[1000:]
            self.client.log_batch(self.run_id, metrics=chunk)

    def log_artifact(self, path: Path, folder: str | None = None) -> None:
        self.flush()
        self.client.log_artifact(self.run_id, str(path), artifact_path=folder)

    def log_dict(self, data: dict, artifact_file: str) -> None:
        self.client.log_dict(self.run_id, data, artifact_file)

    def end(self, status: str = "FINISHED") -> None:
        self.flush()
        self.client.set_terminated(self.run_id, status=status)
