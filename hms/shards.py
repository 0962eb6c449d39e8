"""Sharded, resumable, parallel stages.

A stage is a list of :class:`Shard` jobs, each writing one file. A shard whose file exists and
carries the same ``input_digest`` (hash of the profile sections it depends on, its input files and
the code version) is reused, so an interrupted run resumes without redoing finished shards, and a
changed profile redoes exactly what it invalidates. Shards run in worker processes (pybullet
holds the GIL, so threads would not help); results come back in shard order.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import hms

ProgressFn = Callable[[int, int, str], None]  # (done, total, message)


@dataclass(frozen=True)
class Shard:
    stage: str
    split: str
    index: int
    output: Path
    inputs: tuple[Path, ...] = ()
    config_digest: str = ""
    #: how workers load the profile (a name or a file path); not part of the digest
    profile_ref: str = ""

    @property
    def name(self) -> str:
        return f"{self.stage}/{self.split}/{self.index:05d}"

    def input_digest(self) -> str:
        h = hashlib.sha256()
        h.update(f"{self.stage}|{self.split}|{self.index}|{self.config_digest}|{hms.__version__}".encode())
        for p in self.inputs:
            h.update(file_digest(p).encode())
        return h.hexdigest()[:16]


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def stats_path(output: Path) -> Path:
    """Per-shard statistics (timings included) live beside the data file, not in it: the data
    files stay byte-identical between runs while reused shards still report their numbers."""
    return output.with_name(output.stem + ".stats.json")


def _save_stats(output: Path, stats: dict) -> None:
    from hms.io import atomic_write_text

    atomic_write_text(stats_path(output), json.dumps(stats, sort_keys=True) + "\n")


def _load_stats(output: Path) -> dict:
    try:
        return json.loads(stats_path(output).read_text())
    except (OSError, ValueError):
        return {}


def stored_digest(path: Path) -> str | None:
    """The ``meta.input_digest`` of an existing shard file, or None (missing or unreadable)."""
    try:
        with open(path) as f:
            return json.load(f)["meta"]["input_digest"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


@dataclass
class StageResult:
    ran: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0

    def add_stats(self, stats: dict) -> None:
        for k, v in stats.items():
            self.stats[k] = self.stats.get(k, 0) + v


def _run_one(worker: Callable[[Shard], dict], shard: Shard) -> dict:
    """Run a shard and write its stats beside its data file, in the worker (so that a failing
    sibling shard cannot leave a finished one without them)."""
    stats = worker(shard)
    _save_stats(shard.output, stats)
    return stats


def run_shards(
    shards: list[Shard],
    worker: Callable[[Shard], dict],
    workers: int,
    progress: ProgressFn | None = None,
) -> StageResult:
    """Run ``worker(shard)`` for every shard that is not up to date; returns summed stats.

    ``worker`` must be a module-level function (it is sent to other processes) that writes
    ``shard.output`` atomically with ``meta.input_digest == shard.input_digest()`` and returns a
    dict of numeric statistics.
    """
    t0 = time.perf_counter()
    result = StageResult()
    todo = []
    for s in shards:
        if stored_digest(s.output) == s.input_digest():
            result.reused.append(s.name)
            result.add_stats(_load_stats(s.output))
        else:
            todo.append(s)
    total, done = len(shards), len(result.reused)
    if progress:
        progress(done, total, f"{done} shard(s) up to date, {len(todo)} to run")
    if todo:
        if workers <= 1 or len(todo) == 1:
            for s in todo:
                result.add_stats(_run_one(worker, s))
                result.ran.append(s.name)
                done += 1
                if progress:
                    progress(done, total, s.name)
        else:
            ctx = mp.get_context("spawn")  # no inherited pybullet or Dagster state
            with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool:
                futures = {pool.submit(_run_one, worker, s): s for s in todo}
                for fut in as_completed(futures):
                    s = futures[fut]
                    try:
                        result.add_stats(fut.result())
                    except Exception as e:
                        for f in futures:
                            f.cancel()
                        raise RuntimeError(f"shard {s.name} failed: {e}") from e
                    result.ran.append(s.name)
                    done += 1
                    if progress:
                        progress(done, total, s.name)
    result.ran.sort()
    result.seconds = time.perf_counter() - t0
    return result
