"""A stage's folder holds exactly what its profile asks for: stale outputs of a larger profile
are removed (issue 9 item 6); temporaries of interrupted runs are removed at the stage's start
(item 5); a second whole run, killed three times and finished, has every byte of the first."""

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


def test_a_run_killed_thrice_then_finished_has_every_byte_of_an_uninterrupted_one(request, runs_dir, tmp_path):
    """A second ``hms run --profile ci``, in a fresh folder and with its own Dagster instance, gets
    kill -9 of its whole process group three times in its generation half: during the object
    import (a model half written), the physics, the renders. A plain rerun resumes and finishes the
    whole pipeline; every file of it has the bytes of the session's uninterrupted run, but those
    INHERENTLY_VARYING lists (each with its reason), and nothing is left over or missing: the run
    is the same twice, and the same after kills. The killed runs are marked failed in the instance.

    The rerun runs as a user's does, with the terminal's bars, so its output also shows the
    progress of the long stages: a bar per model (which of how many, steps, loss) and the
    search's shards; in the Dagster log, the same figures as lines.

    It asks for the session's run only to compare with it, after its own: it starts while the
    session's run is being made (it is not among the tests that wait for it)."""
    import re
    import subprocess
    import sys

    from dagster import DagsterInstance, DagsterRunStatus

    from hms.contents import INHERENTLY_VARYING, differences, run_contents
    from hms.profiles import load_profile

    runs = tmp_path / "runs"
    runs.mkdir()
    env = {**os.environ, "HMS_RUNS": str(runs)}
    env.pop("HMS_DAGSTER_HOME", None)  # the profile's own instance, under runs/ci/dagster
    root = runs / "ci"
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci"]

    def start():
        return subprocess.Popen([*cmd, "--no-progress"], env=env, start_new_session=True, stdout=subprocess.DEVNULL,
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
    final = subprocess.run([*cmd, "--log-level", "INFO"], capture_output=True, text=True, timeout=900, env=env)
    assert final.returncode == 0, final.stderr[-3000:]
    assert "marked failed" in final.stderr
    assert temporaries() == []
    with DagsterInstance.from_config(str(root / "dagster")) as instance:
        statuses = [r.status for r in instance.get_runs()]
    assert statuses.count(DagsterRunStatus.FAILURE) == 3 and DagsterRunStatus.STARTED not in statuses, statuses

    request.getfixturevalue("ci_run")  # the session's run, uninterrupted (made meanwhile, or before)
    a, b = run_contents(runs_dir / "ci"), run_contents(root)
    assert len(a) > 500 and not differences(a, b), differences(a, b)[:20]  # nothing different, missing or left over
    # the exceptions do exist and do vary (else they would not be listed)
    assert {"dagster/*", "mlflow/*", "search/episodes/*.rrd"} <= set(INHERENTLY_VARYING)
    rrd = sorted((root / "search" / "episodes").rglob("*.rrd"))[0]
    assert rrd.read_bytes() != (runs_dir / "ci" / rrd.relative_to(root)).read_bytes()

    err = final.stderr.replace("\r", "\n")
    models = list(load_profile("ci").training.models)
    for k, name in enumerate(models, 1):  # the bar of every model, finished, with its loss
        assert re.search(rf"trained_models {k}/{len(models)} {name}: 100%.*6/6 .*loss \d", err), (name, err[-3000:])
        assert re.search(rf"trained_models: model {k}/{len(models)} {name}: step 6/6, loss \d.*s elapsed", err), name
    assert re.search(r"trained_models \d/\d hms_frozen_efficientnet feature pass: 100%", err)
    assert re.search(r"search_episodes: 100%.*1/1", err)
    assert re.search(r"object_placements: 100%", err)  # and the generation's, as before
