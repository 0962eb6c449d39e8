"""Worker processes come from a fork server (hms.core.forkserver): the heavy libraries already
imported, nothing of the parent's state, and the parent's environment as it is when the pool
starts (not as it was when the server started)."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap

from hms.core.forkserver import in_worker, process_pool


def _state(_: int) -> dict:
    return {"pid": os.getpid(), "ppid": os.getppid(), "setting": os.environ.get("HMS_FORKSERVER_TEST"),
            "torch": "torch" in sys.modules, "pybullet": "pybullet" in sys.modules,
            "dagster": "dagster" in sys.modules, "marker": "tests._parent_only_marker" in sys.modules,
            "cwd": os.getcwd(), "frozen": gc.get_freeze_count(), "collected": len(gc.get_objects())}


def test_workers_have_the_preload_the_parents_environment_of_now_and_none_of_its_state(tmp_path, monkeypatch):
    import dagster  # noqa: F401  (imported here: a worker must not inherit it)

    sys.modules["tests._parent_only_marker"] = sys  # parent-only state: a forked copy of us would have it
    try:
        monkeypatch.setenv("HMS_FORKSERVER_TEST", "first")
        with process_pool(2) as pool:
            first = list(pool.map(_state, range(2)))
        monkeypatch.setenv("HMS_FORKSERVER_TEST", "second")  # the server runs on with the old environment
        monkeypatch.chdir(tmp_path)
        with process_pool(1) as pool:
            (second,) = list(pool.map(_state, range(1)))
    finally:
        del sys.modules["tests._parent_only_marker"]
    for s in (*first, second):
        assert s["pid"] != os.getpid() and s["ppid"] != os.getpid()  # forked by the server, not by us
        assert s["pybullet"]  # imported before the task asked for it (torch too, unless a generation-only
        # run started this process's server: test_a_generation_run_starts_the_server_without_torch)
        assert not s["dagster"] and not s["marker"], s
        # what the worker started with is frozen: its collections walk only what it made since
        assert s["frozen"] > 2 * s["collected"], (s["frozen"], s["collected"])
    assert [s["setting"] for s in first] == ["first", "first"] and second["setting"] == "second"
    assert second["cwd"] == str(tmp_path)
    assert len({s["ppid"] for s in (*first, second)}) == 1  # one server for both pools


def test_a_generation_run_starts_the_server_without_torch(tmp_path):
    """``start(learning=False)`` (a generation-only ``hms run``): the server imports no torch."""
    probe = tmp_path / "probe.py"
    probe.write_text(textwrap.dedent("""
        import sys
        from hms.core.forkserver import process_pool, start

        def seen(_):
            return "torch" in sys.modules, "pybullet" in sys.modules, "mlflow.store.tracking.sqlalchemy_store" in sys.modules

        if __name__ == "__main__":
            start(learning=sys.argv[1] == "1")
            with process_pool(1) as pool:
                print(*pool.map(seen, [0]))
    """))
    out = {}
    for learning in ("0", "1"):
        proc = subprocess.run([sys.executable, str(probe), learning], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[learning] = proc.stdout.strip()
    assert out == {"0": "(False, True, False)", "1": "(True, True, True)"}  # MLflow's store too: each training process opens it


def _pools_of_a_worker() -> dict:
    with process_pool(2) as pool:
        children = list(pool.map(_state, range(2)))
    return {"self": _state(0), "children": children}


def test_a_one_shot_worker_is_forked_by_the_server_and_forks_its_own_pools():
    """``in_worker``: the task runs in a process the server forked (not in ours), and a pool it
    starts forks that process (a second fork server would import everything again)."""
    seen = in_worker(_pools_of_a_worker)
    me = seen["self"]
    assert me["pid"] != os.getpid() and me["ppid"] != os.getpid() and not me["dagster"], me
    assert all(c["ppid"] == me["pid"] for c in seen["children"]), seen
    with process_pool(1) as pool:  # ours still come from the server
        assert list(pool.map(_state, range(1)))[0]["ppid"] == me["ppid"]
