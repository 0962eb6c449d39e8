"""Shared fixtures. Tests run the ``ci`` profile with outputs in a temporary ``HMS_RUNS``.

The whole ci pipeline is materialised once per session, in process, through Dagster
(``ci_run``); tests that need the data read it from there.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import pytest


@contextmanager
def _environ(name: str, value: str):
    """``os.environ[name]`` set to ``value`` inside the block (inherited by the processes started
    in it), then as it was."""
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


@pytest.fixture(scope="session")
def runs_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("runs")
    with _environ("HMS_RUNS", str(d)):  # inherited by worker processes
        yield d


@pytest.fixture(scope="session", autouse=True)
def _temporaries_in_the_sessions_folder(tmp_path_factory):
    """The temporary files of the processes the tests start go into this worker's folder of the
    session (``TMPDIR``), which pytest removes with the session's others: what a process killed
    by a test leaves behind (multiprocessing's ``pymp-*`` folders of a kill -9'd ``hms run``,
    Chromium's ``org.chromium.Chromium.*``) no longer piles up in /tmp, run after run."""
    d = tmp_path_factory.getbasetemp() / "tmp"
    d.mkdir(exist_ok=True)
    # this process's own temporaries too (an in-process Dask cluster's dask-scratch-space, the
    # torchinductor_<user> folder torch._dynamo's import makes): `tempfile` keeps the folder it
    # found first, and pytest's basetemp has already asked it for /tmp
    cached, tempfile.tempdir = tempfile.tempdir, str(d)
    try:
        with _environ("TMPDIR", str(d)):
            yield d
    finally:
        tempfile.tempdir = cached


@pytest.fixture(scope="session", autouse=True)
def _torch_threads_of_a_worker_share():
    """Under pytest-xdist, torch's intra-op threads in each worker: its share of the cores (one
    here: four workers on two cores). Two threads a worker only wait for each other on cores the
    other workers hold: `tests/test_learning_model.py` beside three busy processes took 13.1-14.6
    CPU s with two threads and 5.3-5.5 with one, in half the wall time (2026-12-22). The stages'
    own thread counts are the product's (training's ``threads``, one per search worker), set in
    their code, not here."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT") or 0)
    if workers:
        import torch

        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        torch.set_num_threads(max(1, cores // workers))


@pytest.fixture(scope="session")
def ci_profile(runs_dir):
    from hms.profiles import load_profile

    return load_profile("ci")


def _materialise_ci():
    """Every asset of the ci profile (with its checks) materialised in process, into HMS_RUNS."""
    from dagster import DagsterInstance, materialize

    from pipeline.definitions import ALL_ASSETS, ALL_CHECKS
    from pipeline.resources import HMSProfile

    with DagsterInstance.ephemeral() as instance:
        return materialize([*ALL_ASSETS, *ALL_CHECKS], instance=instance, resources={"hms": HMSProfile(profile="ci")})


@pytest.fixture(scope="session")
def ci_run(ci_profile, runs_dir, tmp_path_factory):
    """The whole ci pipeline materialised once per session, in process, through Dagster.

    Under pytest-xdist (``-n 2``: ``make test``) the first worker to get here materialises it
    into a folder the session's workers share, and keeps its events; each worker then copies
    the finished run into its own ``runs_dir`` (tests may change their copy) and gets the same
    result object, rebuilt from the events. One ci run per session instead of one per worker."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        yield _materialise_ci()
        return
    import fcntl

    from dagster import DagsterRun
    from dagster._core.execution.execute_in_process_result import ExecuteInProcessResult
    from dagster._serdes import deserialize_value, serialize_value

    shared = tmp_path_factory.getbasetemp().parent / "ci-run"  # the session's, above each worker's own
    shared.mkdir(exist_ok=True)
    events = shared / "result.json"
    with open(shared / ".lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the others wait here while the first materialises
        if not events.exists():
            os.environ["HMS_RUNS"] = str(shared / "runs")
            try:
                result = _materialise_ci()
            finally:
                os.environ["HMS_RUNS"] = str(runs_dir)
            tmp = events.with_suffix(".tmp")
            tmp.write_text(serialize_value([list(result.all_events), result.dagster_run]))
            tmp.replace(events)
    copy_tree(shared / "runs" / "ci", runs_dir / "ci")
    all_events, run = deserialize_value(events.read_text())
    assert isinstance(run, DagsterRun)
    yield ExecuteInProcessResult(all_events, run, None, job_def=None)


@pytest.fixture(scope="session", autouse=True)
def _ci_run_first_on_one_worker(request):
    """Under pytest-xdist, the first worker (gw0) materialises the ci run before its first test,
    while the others run the tests that do not need it (they go first: see
    ``pytest_collection_modifyitems``); a worker that gets to a test needing it later finds it
    made, instead of one materialising it late while the others wait."""
    if os.environ.get("PYTEST_XDIST_WORKER") == "gw0" and any(
            "ci_run" in getattr(item, "fixturenames", ()) for item in request.session.items):
        request.getfixturevalue("ci_run")


@pytest.fixture(scope="session")
def ci_library(ci_run, ci_profile):
    from hms.objects.stage import load_library

    return load_library(ci_profile)


@pytest.fixture
def profile_file(tmp_path):
    """Write a variant of the ci profile to a temporary file: ``profile_file(**yaml_overrides)``."""
    import yaml

    from hms.core.config import profiles_dir

    def make(name: str = "ci", edit=None) -> Path:
        data = yaml.safe_load((profiles_dir() / "ci.yaml").read_text())
        if edit:
            edit(data)
        data["name"] = name
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data))
        return path

    return make


def copy_tree(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst, dirs_exist_ok=True)


# --- the suite leaves the user's Dagster instances alone ------------------------------------
#
# What must not change is what the suite's processes write into the user's instances (the
# repository's runs/dagster and runs/<profile>/dagster), not their files: a `hms dev` the user
# has open writes heartbeats and UI state into them all the time. A run is the suite's when
# `hms run` tagged it (pipeline.cli._process_tags) with this pytest process as its process or its
# parent, or with outputs outside the user's runs/ (the suite's temporary HMS_RUNS); runs the
# user starts meanwhile (`hms run`, the UI's launches) are none of these.

def _user_runs_root() -> Path:
    from hms.core.paths import repo_root

    return (repo_root() / "runs").resolve()


def _user_instances(root: Path | None = None) -> dict[str, dict[str, dict[str, str]]]:
    """``{instance folder: {run id: tags}}`` of the user's Dagster instances, read only."""
    import sqlite3

    runs = root or _user_runs_root()
    out: dict[str, dict[str, dict[str, str]]] = {}
    for d in [runs / "dagster", *sorted(runs.glob("*/dagster"))]:
        if not d.is_dir():
            continue
        found = out.setdefault(str(d), {})
        for db in sorted(d.rglob("runs.db")):
            try:
                con = sqlite3.connect(f"{db.as_uri()}?mode=ro", uri=True, timeout=10)
                try:
                    for (run_id,) in con.execute("SELECT run_id FROM runs"):
                        found.setdefault(run_id, {})
                    for run_id, key, value in con.execute("SELECT run_id, key, value FROM run_tags"):
                        found.setdefault(run_id, {})[key] = value
                finally:
                    con.close()
            except sqlite3.Error:
                continue  # not a run storage (yet): nothing of the suite's in it
    return out


def _suite_runs(before: dict, after: dict, pid: int | None = None, root: Path | None = None) -> list[str]:
    """The runs in ``after`` and not in ``before`` that the suite's processes wrote (see above)."""
    me, user_runs = str(pid or os.getpid()), str(root or _user_runs_root())
    out = []
    for inst, runs in sorted(after.items()):
        for run_id, tags in sorted(runs.items()):
            if run_id in before.get(inst, {}):
                continue
            if me in (tags.get("hms/pid"), tags.get("hms/ppid")) or tags.get("hms/runs", user_runs) != user_runs:
                out.append(f"{inst}: run {run_id} (outputs in {tags.get('hms/runs', '?')})")
    return out


#: the tests that take longest, longest first (wall seconds in the suite of 2026-12-21, 4 workers
#: on 2 cores, in brackets). A scheduling hint only: a name missing here changes the order, never
#: what runs.
LONG_TESTS = (
    "test_faults.py::test_a_run_killed_thrice_then_finished",  # (251 on 2026-12-21 23:44: the kill -9s and the second ci run)
    "test_determinism.py::test_outputs_do_not_depend_on_shard_size_or_workers",  # (213, the ci run's set-up included)
    "test_browser.py::test_dagster_ui_shows_every_stage",  # (133, with the module's hms run)
    "test_browser.py::test_replay_web_viewer",  # (50)
    "test_learned_files.py::test_training_gives_the_same_bytes_twice",  # (43)
    "test_evaluation_faults.py::test_kill_9_mid_evaluation",  # (36)
    "test_learned_files.py::test_every_fault_is_found",  # (32)
    "test_training_processes.py::test_one_process_at_a_time",  # (32)
    "test_descriptions.py::test_ci_library_descriptions_are_unique",  # (31)
    "test_instances.py::test_a_run_goes_to_its_profiles_instance",  # (29)
    "test_faults.py::test_shrinking_a_profile",  # (28)
    "test_inputs.py::test_dev_serves_the_ui",  # (27)
    "test_instances.py::test_the_suites_runs_in_a_users_instance",  # (26)
    "test_home.py::test_servers_leave_home_alone_and_stop_with_hms",  # (24-25 each)
    "test_learning.py::test_tiny_model_overfits_tiny_dataset",  # (20-23 each)
    "test_browser.py::test_mlflow_lists_the_training_runs",  # (21)
    "test_memory.py::test_a_search_worker_keeps_nothing",  # (21)
    "test_cli.py::test_hms_run_selection_through_the_console_script",  # (20)
    "test_search_pipeline.py::test_carried_thresholds",  # (17)
    "test_training_faults.py::test_kill_9_mid_training",  # (17)
    "test_checks.py::test_checks_shared_over_processes",  # (17)
    "test_dask.py::test_layouts_and_placements_on_a_local_cluster",  # (17)
)


def _rank(item) -> int:
    """The test's place in LONG_TESTS (len(LONG_TESTS) for the rest)."""
    return next((k for k, name in enumerate(LONG_TESTS) if name in item.nodeid), len(LONG_TESTS))


def _interleaved(items: list) -> list:
    """The long tests, longest first, each followed by one of the others, then the rest: a worker
    holds its running test and one more (:func:`pytest_xdist_make_scheduler`), so that one queued
    behind a long test is a short one."""
    long = sorted((i for i in items if _rank(i) < len(LONG_TESTS)), key=_rank)
    rest = [i for i in items if _rank(i) == len(LONG_TESTS)]
    out = []
    for k, item in enumerate(long):
        out.append(item)
        if k < len(rest):
            out.append(rest[k])
    return out + rest[len(long):]


def pytest_xdist_make_scheduler(config, log):
    """pytest-xdist's load scheduler, but a worker holds at most its running test and one more.
    xdist's own fills a worker that runs short tests with up to a quarter of its share: on
    2026-12-21 one worker took the browser's Dagster UI test (333 s) with the next long tests
    queued behind it, and ran them one after the other until 884 s while the others had finished
    at 473-502 s. (It steals nothing back; ``--dist worksteal`` splits the suite into contiguous
    quarters, which would put the long ci tests on one worker.) The first handout is xdist's own:
    two tests a worker with ``make test``'s ``--maxschedchunk 2``."""
    from xdist.scheduler import LoadScheduling

    class ShortQueues(LoadScheduling):
        def check_schedule(self, node, duration: float = 0) -> None:
            if node.shutting_down:
                return
            if not self.pending:
                node.shutdown()
                return
            held = len(self.node2pending[node])
            if held < 2:
                self._send_tests(node, 2 - held)

    return ShortQueues(config, log)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist, the tests that need the ci run go last: while the first worker
    materialises it, the others run the rest instead of waiting for it. Within each group the
    long ones go first, longest first, one to a pair (:func:`_interleaved`)."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        needs = [i for i in items if "ci_run" in getattr(i, "fixturenames", ())]
        free = [i for i in items if "ci_run" not in getattr(i, "fixturenames", ())]
        items[:] = _interleaved(free) + _interleaved(needs)


def pytest_sessionstart(session):
    session.config._hms_user_instances = _user_instances()


def pytest_sessionfinish(session, exitstatus):
    before = getattr(session.config, "_hms_user_instances", None)
    if before is None:
        return
    written = _suite_runs(before, _user_instances())
    if written:
        print(f"\nthe tests wrote into the user's Dagster instance(s) under runs/: {written[:5]}", file=sys.stderr)
        session.exitstatus = 1
