"""Experiment tracking: every training run is an MLflow run in a local store.

The store is what the caller passes (e.g. ``sqlite:///runs/<profile>/mlflow/mlflow.db``); the
artifacts go beside the database (``.../mlflow/artifacts``) unless told otherwise, never into
the working directory (MLflow's default). The client is used directly, not MLflow's global
"active run", so two trainings in one process cannot log into each other's run. Per-step
metrics are buffered and written in batches (one SQLite transaction per flush rather than per
value: 5000 steps x 3 metrics would otherwise cost about a minute).
"""

from __future__ import annotations

import os
import time
from pathlib import Path


def default_artifact_location(tracking_uri: str) -> str | None:
    """``sqlite:///dir/mlflow.db`` -> ``file:///dir/artifacts``; a file store keeps its own."""
    if tracking_uri.startswith("sqlite:///"):
        return (Path(tracking_uri[len("sqlite:///"):]).resolve().parent / "artifacts").as_uri()
    return None


class MlflowRun:
    """One MLflow run: params, buffered step metrics, final metrics, artifacts."""

    def __init__(self, tracking_uri: str, experiment: str, run_name: str, tags: dict | None = None,
                 artifact_location: str | None = None, flush_every: int = 200) -> None:
        os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
        from mlflow.tracking import MlflowClient

        if tracking_uri.startswith("sqlite:///"):
            Path(tracking_uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
        self.client = MlflowClient(tracking_uri=tracking_uri)
        exp = self.client.get_experiment_by_name(experiment)
        if exp is None:
            exp_id = self.client.create_experiment(experiment,
                                                   artifact_location=artifact_location or default_artifact_location(tracking_uri))
        else:
            exp_id = exp.experiment_id
        self.run = self.client.create_run(exp_id, run_name=run_name, tags=tags or {})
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
