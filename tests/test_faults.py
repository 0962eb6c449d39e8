"""A stage's folder holds exactly what its profile asks for: stale outputs of a larger profile
are removed (issue 9 item 6); temporaries of interrupted runs are removed at the stage's start
(item 5)."""

from __future__ import annotations

import os

from tests.conftest import copy_tree


def _build_all(profile):
    from hms.dataset.stage import build_split
    from hms.layout.stage import build_layouts
    from hms.objects.stage import build_library
    from hms.physics.stage import build_placements
    from hms.vision.stage import build_renders

    for build in (build_library, build_layouts, build_placements, build_renders, build_split):
        build(profile)


def test_shrinking_a_profile_removes_what_it_no_longer_asks_for(ci_run, ci_profile, profile_file, tmp_path, monkeypatch):
    from hms.core.io import read_json
    from hms.core.paths import profile_dir
    from hms.houses.plan import STAGE_SHARDS
    from hms.profiles import load_profile
    from pipeline.checks import check_files

    runs = tmp_path / "runs"
    copy_tree(profile_dir("ci"), runs / "ci")
    monkeypatch.setenv("HMS_RUNS", str(runs))
    root = runs / "ci"
    foreign = root / "renders" / "train" / "notes.txt"  # not the stage's naming: never removed
    foreign.write_text("mine")

    def shrink(d):
        d["generation"].update(train_graphs=2, test_graphs=1)
        d["objects"]["variants_per_category"] = 5

    small = load_profile(profile_file(name="ci", edit=shrink))
    _build_all(small)
    names = lambda d: sorted(p.name for p in d.iterdir())  # noqa: E731
    for stage in ("layouts", "placements"):
        assert names(root / stage / "train") == ["shard-00000.files.json", "shard-00000.json", "shard-00000.stats.json"]
    assert names(root / "renders" / "train") == ["notes.txt", "shard-00000.files.json", "shard-00000.json",
                                                 "shard-00000.stats.json", "train_00000", "train_00001"]
    assert names(root / "renders" / "test") == ["shard-00000.files.json", "shard-00000.json", "shard-00000.stats.json",
                                                "test_00000"]
    assert [n for n in names(root / "dataset" / "train") if not n.startswith("shard-")] == ["train_00000.json",
                                                                                           "train_00001.json"]
    assert len(read_json(root / "dataset" / "index.json")["train"]) == 2
    models = [n for n in names(root / "objects" / "procedural") if n.startswith("proc_")]
    assert models and not [n for n in models if n.endswith("_05")] and len(models) == 5 * 26
    for stage in ("objects", *STAGE_SHARDS):
        assert check_files(small, stage)[0] == []
    # every shelf file the renders of the remaining houses need is still there
    houses = {d.name for d in (root / "renders" / "train").iterdir() if d.is_dir()}
    assert all(any((root / "renders" / "train" / h).glob("s*.npz")) for h in houses)
    assert foreign.read_text() == "mine"


def test_temporaries_of_an_interrupted_run_are_removed_at_the_stage_start(ci_run, ci_profile, tmp_path, monkeypatch):
    from hms.core.paths import profile_dir
    from hms.objects.stage import build_library
    from hms.vision.stage import build_renders

    runs = tmp_path / "runs"
    copy_tree(profile_dir("ci"), runs / "ci")
    monkeypatch.setenv("HMS_RUNS", str(runs))
    root = runs / "ci"
    left = [root / "renders" / "train" / "train_00000" / ".s9.png.a1b2c3.tmp",
            root / "renders" / "train" / ".shard-00000.json.x9y8.tmp"]
    for f in left:
        f.write_bytes(b"partial")
    half_model = root / "objects" / "procedural" / ".proc_towels_04.k2j3"
    half_model.mkdir()
    (half_model / "visual.obj").write_text("v 0 0 0\n")
    os.remove(root / "objects" / "library.digest")  # the library is checked again (and reused)
    build_library(ci_profile)
    build_renders(ci_profile)
    assert not any(f.exists() for f in left) and not half_model.exists()
    assert not list(root.rglob("*.tmp")) and not list(root.rglob(".proc_*"))


def _shard_files(folder):
    return [p for p in folder.rglob("shard-*.json") if not p.name.endswith((".files.json", ".stats.json"))]


def _wait_and_kill(proc, ready, timeout=240.0):
    """Kill the whole process group of ``proc`` (kill -9) as soon as ``ready()``; False if the run
    ended first."""
    import signal
    import time

    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            return False
        if ready():
            os.killpg(proc.pid, signal.SIGSTOP)  # frozen: is it still the moment asked for?
            if ready():
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                return True
            os.killpg(proc.pid, signal.SIGCONT)
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("the stage never started")


def test_kill_9_at_three_points_then_a_rerun_gives_the_bytes_of_an_uninterrupted_run(ci_run, tmp_path):
    """kill -9 of the whole ``hms run`` during the object import, the physics and the renders;
    the rerun resumes, leaves no temporaries and gives the uninterrupted run's bytes; the killed
    runs are marked failed in the Dagster instance."""
    import hashlib
    import subprocess
    import sys

    from hms.core.paths import profile_dir

    runs, home = tmp_path / "runs", tmp_path / "dagster"
    runs.mkdir()
    home.mkdir()
    env = dict(os.environ, HMS_RUNS=str(runs), HMS_DAGSTER_HOME=str(home))
    root = runs / "ci"
    # the generation only: the three kills land in it, and it is what is compared (the learning
    # half's own kill -9 tests: test_training_faults.py, test_evaluation_faults.py)
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--no-progress", "--select", "*dataset_split"]

    def start():
        return subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)

    def temporaries():
        return [*root.rglob("*.tmp"), *root.rglob(".proc_*")]

    points = {  # the object import with a model half written, the physics, the renders mid-shelf
        "objects": lambda: any((root / "objects" / "procedural").glob(".proc_*")),
        # some placement shards done, not all (ci: 3): the kill lands inside the physics stage
        "physics": lambda: 0 < len(_shard_files(root / "placements")) < 3,
        "renders": lambda: any((root / "renders").rglob(".*.tmp")) or len(list((root / "renders").rglob("*.npz"))) > 40,
    }
    killed, left = 0, []
    for name, ready in points.items():
        killed += _wait_and_kill(start(), ready)
        left += temporaries()
    assert killed == 3 and left  # a half-written model folder at least
    final = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert final.returncode == 0, final.stderr[-2000:]
    assert "marked failed" in final.stderr

    def contents(d):  # the generation stages' folders (not other assets' outputs, e.g. training)
        return {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for stage in ("objects", "layouts", "placements", "renders", "dataset")
                for p in sorted((d / stage).rglob("*")) if p.is_file() and not p.name.endswith(".stats.json")}

    want, got = contents(profile_dir("ci")), contents(root)
    assert sorted(set(got) ^ set(want)) == []  # no leftovers, nothing missing
    assert temporaries() == []
    assert [k for k in want if want[k] != got[k]] == []
    from dagster import DagsterInstance, DagsterRunStatus

    with DagsterInstance.from_config(str(home)) as instance:
        statuses = [r.status for r in instance.get_runs()]
    assert statuses.count(DagsterRunStatus.FAILURE) == 3 and DagsterRunStatus.STARTED not in statuses, statuses
