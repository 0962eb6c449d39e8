"""Nothing outside runs/, no telemetry: the viewers and servers ``hms`` starts (``hms replay --web``,
``hms mlflow``, ``hms dev``) write nothing into the user's home and print no analytics banner, and
stopping ``hms`` (SIGTERM to its pid) stops the whole server it started, workers included.

Each runs on a copy of the session's ci run with ``HOME`` an empty folder, the XDG variables and
every telemetry switch unset (what a fresh login has), until it serves on 127.0.0.1; it is then
stopped by the pid of the ``hms`` process. ~35 s together on 2 cores (MLflow's server takes ~20 s
to start); deselect with -m 'not dev_server'.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.cli import STOP_GRACE_S

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.dev_server

#: what the tools print when their analytics or telemetry are on (Rerun's first-start banner,
#: Dagster's notice)
BANNER = re.compile(r"Welcome to Rerun|anonymous usage data|rerun analytics disable|collect usage statistics", re.I)
#: variables a test environment (or CI) may have that would switch the telemetry off by themselves
UNSET = ("MPLCONFIGDIR", "DAGSTER_HOME", "HMS_DAGSTER_HOME", "CI", "DO_NOT_TRACK", "MLFLOW_DISABLE_TELEMETRY",
         "MLFLOW_ENABLE_TELEMETRY", "RERUN_ANALYTICS", "FORCE_RERUN_ANALYTICS", "HF_HUB_DISABLE_TELEMETRY")


@pytest.fixture(scope="module")
def ci_copy(ci_run, runs_dir, tmp_path_factory) -> Path:
    """The session's ci run, as far as the three need it (its episodes and MLflow store)."""
    runs = tmp_path_factory.mktemp("home_runs")
    for part in ("search", "mlflow"):
        shutil.copytree(runs_dir / "ci" / part, runs / "ci" / part)
    return runs


def _free_port(taken: tuple[int, ...] = ()) -> int:
    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in taken:
            return port


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _group(pgid: int) -> list[int]:
    """The live (not zombie) processes of a process group."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _episode(runs: Path) -> str:
    import pandas as pd

    index = pd.read_parquet(runs / "ci" / "search" / "episodes.parquet")
    return str(index[index["logged"]].iloc[0]["episode"])


def _cases(runs: Path) -> dict[str, tuple[list[str], list[int]]]:
    ports: list[int] = []
    for _ in range(4):
        ports.append(_free_port(tuple(ports)))
    web, rrd, ml, dev = ports
    return {
        "replay": (["replay", "--profile", "ci", "--web", _episode(runs), "--port", str(web), "--rrd-port", str(rrd)],
                   [web, rrd]),
        "mlflow": (["mlflow", "--profile", "ci", "--port", str(ml)], [ml]),
        "dev": (["dev", "--profile", "ci", "--port", str(dev)], [dev]),
    }


@pytest.mark.parametrize("command", ["replay", "mlflow", "dev"])
def test_servers_leave_home_alone_and_stop_with_hms(ci_copy, tmp_path, command):
    runs = ci_copy
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in UNSET and not k.startswith("XDG_")}
    env.update(HOME=str(home), HMS_RUNS=str(runs))
    args, ports = _cases(runs)[command]
    log = tmp_path / f"{command}.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args], env=env, cwd=tmp_path, stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    server = None
    try:
        deadline = time.monotonic() + 120
        while not all(_listening(p) for p in ports):
            assert proc.poll() is None, f"hms {command} exited ({proc.returncode}):\n{log.read_text()[-3000:]}"
            assert time.monotonic() < deadline, f"hms {command}: {ports} not served in 120 s:\n{log.read_text()[-3000:]}"
            time.sleep(0.3)
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        assert len(children) == 1, children
        server = int(children[0])  # the server's own process group (hms starts it as a group leader)
        assert os.getpgid(server) == server and len(_group(server)) >= 1
        time.sleep(2)  # what a tool writes just after it starts (an id, a first-session file)

        stopped = time.monotonic()
        os.kill(proc.pid, signal.SIGTERM)  # stopped by the pid of hms, as a service manager would
        assert proc.wait(timeout=STOP_GRACE_S + 20) == 0, log.read_text()[-3000:]
        took = time.monotonic() - stopped
        left = _group(server)
        assert not left, f"hms {command}: {len(left)} process(es) of the server outlived it: {left}"
        assert took < STOP_GRACE_S + 5, took
        assert not any(_listening(p) for p in ports)
    finally:
        for pgid in (proc.pid, server):
            if pgid is not None:
                try:
                    os.killpg(pgid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        proc.wait()
    text = log.read_text()
    assert not BANNER.search(text), BANNER.search(text)[0] + "\n" + text[-3000:]
    assert "Traceback" not in text, text[-3000:]  # a clean stop: MLflow's server printed two at SIGINT
    assert sorted(home.rglob("*")) == [], f"hms {command} wrote into HOME: {sorted(home.rglob('*'))[:10]}"
    private = runs / "ci" / ".home"
    assert private.is_dir()  # where the tools' own files went instead
    if command == "replay":
        config = json.loads((private / ".config" / "rerun" / "analytics.json").read_text())
        assert config["analytics_enabled"] is False


def test_rerun_reads_its_analytics_off_from_the_private_home(ci_copy, tmp_path, monkeypatch):
    """Each of the two switches alone keeps Rerun's analytics off: the config file in the private
    home (what `rerun analytics disable` writes), and CI."""
    from hms.core.home import rerun_env
    from hms.episodes.replay import rerun_executable

    monkeypatch.setenv("HMS_RUNS", str(ci_copy))
    home = tmp_path / "home"
    home.mkdir()
    base = {k: v for k, v in os.environ.items() if k not in UNSET and not k.startswith("XDG_")}
    base["HOME"] = str(home)
    env = rerun_env("ci", base)
    assert env["HOME"] != str(home) and Path(env["HOME"]).is_relative_to(ci_copy.resolve())
    for drop in ("CI", None):
        e = {k: v for k, v in env.items() if k != drop}
        proc = subprocess.run([rerun_executable(), "analytics", "config"], env=e, capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert not BANNER.search(proc.stdout + proc.stderr), proc.stdout[-2000:]
        assert json.loads(proc.stdout[proc.stdout.index("{"):])["analytics_enabled"] is False
    assert sorted(home.rglob("*")) == []
    assert not (Path(env["XDG_DATA_HOME"]) / "rerun" / "analytics").exists() or \
        not any((Path(env["XDG_DATA_HOME"]) / "rerun" / "analytics").iterdir())  # no event queued


def test_hms_run_writes_nothing_into_home_or_the_temporary_folder(ci_run, runs_dir, tmp_path):
    """A ``hms run`` whose selection trains (its fork server imports torch, MLflow and
    ``torch._dynamo``, which makes a compiler cache folder in ``$TMPDIR`` by default) leaves an
    empty ``HOME`` and an empty ``TMPDIR`` empty: its caches go to the profile's private home."""
    home, tmp = tmp_path / "home", tmp_path / "tmp"
    home.mkdir()
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in UNSET and not k.startswith(("XDG_", "TORCHINDUCTOR_"))}
    env.update(HOME=str(home), TMPDIR=str(tmp), HMS_RUNS=str(runs_dir))  # the profile's own instance
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--profile", "ci", "--select", "trained_models",
                           "--no-progress"], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "materialised trained_models" in proc.stderr
    assert sorted(tmp.rglob("*")) == [], f"hms run wrote into TMPDIR: {sorted(tmp.rglob('*'))[:10]}"
    assert sorted(home.rglob("*")) == [], f"hms run wrote into HOME: {sorted(home.rglob('*'))[:10]}"
    assert (runs_dir / "ci" / ".home" / ".cache" / "torchinductor").is_dir()  # where torch's folder went
