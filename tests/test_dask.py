"""The sharded stages on a Dask cluster (a 2-worker LocalCluster): the same bytes as the local
process pool, and the cluster's failures named."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import copy_tree


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.name.endswith(".stats.json")}


@pytest.fixture
def cluster(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    runs = tmp_path / "dask_runs"
    runs.mkdir()
    monkeypatch.setenv("HMS_RUNS", str(runs))  # the workers inherit it: the same runs directory
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c:
        yield c, runs


def test_layouts_and_placements_on_a_local_cluster_equal_the_process_pool(ci_run, ci_profile, runs_dir, cluster,
                                                                         monkeypatch):
    from hms.layout.stage import build_layouts
    from hms.physics.stage import build_placements

    c, dask_runs = cluster
    copy_tree(runs_dir / "ci" / "objects", dask_runs / "ci" / "objects")
    monkeypatch.setenv("HMS_DASK_SCHEDULER", c.scheduler_address)
    res = build_layouts(ci_profile)
    assert res.ran and not res.reused  # every shard ran
    ran_on_cluster = c.scheduler.task_prefixes.get("hms")
    assert ran_on_cluster is not None and sum(ran_on_cluster.state_counts.values()) >= len(res.ran)  # on the cluster
    res = build_placements(ci_profile)
    assert res.ran
    for stage in ("layouts", "placements"):
        got, want = _files(dask_runs / "ci" / stage), _files(runs_dir / "ci" / stage)
        assert got.keys() == want.keys() and got == want, stage
    # a rerun on the cluster reuses every shard
    assert not build_layouts(ci_profile).ran


def test_a_scheduler_that_does_not_answer_is_named(ci_profile, tmp_path, monkeypatch):
    from hms.core.errors import ConfigError
    from hms.core.scaleout import run_on_cluster

    with pytest.raises(ConfigError, match="no Dask scheduler answered"):
        list(run_on_cluster("tcp://127.0.0.1:9", print, [], connect_timeout=2))


def _fails(shard):
    raise ValueError(f"broken input in {shard.name}")


def test_a_failing_shard_comes_back_with_its_name(ci_profile, cluster):
    from hms.core.scaleout import run_on_cluster
    from hms.core.shards import Shard

    c, runs = cluster
    s = Shard("layouts", "train", 3, runs / "x.json")
    with pytest.raises(RuntimeError, match=r"shard layouts/train/00003 failed on the Dask cluster: ValueError: broken"):
        list(run_on_cluster(c.scheduler_address, _fails, [s]))


def test_workers_with_another_runs_directory_are_refused(ci_profile, cluster, monkeypatch, tmp_path):
    from hms.core.errors import ConfigError
    from hms.core.scaleout import run_on_cluster

    c, runs = cluster
    monkeypatch.setenv("HMS_RUNS", str(tmp_path / "elsewhere"))  # this process only: the workers kept theirs
    with pytest.raises(ConfigError, match="give the workers the same HMS_RUNS"):
        list(run_on_cluster(c.scheduler_address, _fails, []))
