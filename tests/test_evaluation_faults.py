"""Faults in the evaluation: a search stage killed with ``kill -9`` between two shards resumes
without redoing the finished shard, and ends with the episodes, Table II and episode logs of an
uninterrupted run (the ci run's)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import copy_tree

#: the evaluation in a process of its own, held after its first shard so that the kill lands
#: between shards (where a real interruption leaves finished shards behind)
SCRIPT = """
import sys, time
from hms.profiles import load_profile
from hms.search.evaluate import run_evaluation
profile = load_profile(sys.argv[1])
run_evaluation(profile, progress=lambda done, total, msg: time.sleep(300) if 0 < done < total else None)
"""


def _files(root: Path, pattern: str) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob(pattern))}


def test_kill_9_mid_evaluation_resumes_without_redoing_finished_shards(ci_run, ci_profile, runs_dir, profile_file,
                                                                      tmp_path, monkeypatch):
    import pandas as pd

    from hms.core.shards import record_path, stats_path
    from hms.profiles import load_profile
    from hms.search.evaluate import load_episodes, run_evaluation, search_shards
    from hms.search.stage import build_profile_table2

    runs = tmp_path / "runs"
    for part in ("dataset", "features", "models", "renders/test"):
        copy_tree(runs_dir / "ci" / part, runs / "ci" / part)
    monkeypatch.setenv("HMS_RUNS", str(runs))

    def edit(d):
        d["workers"] = 1
        d.setdefault("search", {})["houses_per_shard"] = 1  # one shard per test graph

    path = profile_file(name="ci", edit=edit)
    profile = load_profile(path)
    shards = search_shards(profile)
    assert len(shards) == ci_profile.generation.test_graphs >= 2
    first, rest = shards[0], shards[1:]

    p = subprocess.Popen([sys.executable, "-c", SCRIPT, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True, env={**os.environ, "HMS_RUNS": str(runs)})
    deadline = time.monotonic() + 300
    while not stats_path(first.output).exists() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.1)
    assert stats_path(first.output).exists(), f"the first shard never finished: {p.stderr.read()[-2000:] if p.poll() is not None else 'timed out'}"
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    assert record_path(first.output).exists() and not any(s.output.exists() for s in rest)

    finished = {q: q.stat().st_mtime_ns for q in [first.output, *first.output.parent.rglob("*.mcap")]}
    result = run_evaluation(profile)
    assert result.reused == [first.name] and result.ran == [s.name for s in rest]
    assert all(q.stat().st_mtime_ns == t for q, t in finished.items()), "a finished shard's files were rewritten"

    def key(e):
        return e["house"], e["row"], e["column"]

    monkeypatch.setenv("HMS_RUNS", str(runs_dir))
    whole = sorted(load_episodes(ci_profile).to_dict("records"), key=key)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    resumed = sorted(load_episodes(profile).to_dict("records"), key=key)
    assert [key(e) for e in resumed] == [key(e) for e in whole] and resumed == whole

    build_profile_table2(profile)
    assert (runs / "ci" / "tables" / "table2.csv").read_bytes() == (runs_dir / "ci" / "tables" / "table2.csv").read_bytes()
    logs = _files(runs / "ci" / "search" / "episodes", "*.mcap")
    assert logs and logs == _files(runs_dir / "ci" / "search" / "episodes", "*.mcap")
    index = pd.read_parquet(runs / "ci" / "search" / "episodes.parquet")
    assert len(index) == len(resumed) and int(index["logged"].sum()) == len(logs)
    assert not list((runs / "ci").rglob("*.tmp")), "temporaries of the killed run are left"
