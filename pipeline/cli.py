"""``hms``: the command line of the HMS pipeline.

    hms run --profile quick                      materialise every asset (through Dagster)
    hms run --profile ci --select "storage_layouts*"   one asset and everything downstream
    hms dev                                       the Dagster UI on http://127.0.0.1:3000
    hms profiles                                  list and validate the run profiles
    hms objects --profile ci [--json]             list the object library
    hms show-shelf --profile ci --house test_00000    a PNG of a shelf with detections and the target
    hms tables --profile ci [--table 1|2]         print Tables I and II
    hms mlflow --profile ci                       the MLflow UI of the training runs on http://127.0.0.1:5000
    hms episodes --profile ci [--pair "hms x hms"]   list the search episodes
    hms replay --profile ci EPISODE [--web]      an episode in the Rerun viewer (web: on 127.0.0.1)

Runs go through the profile's own Dagster instance (``runs/<profile>/dagster``; ``HMS_DAGSTER_HOME``
names one instance for all), so they show up in ``hms dev --profile <profile>``.

Bad input (a profile, an option, a missing or corrupt file, a missing package) exits with
status 2 and one message naming the file, key or option; a failed run or check with status 1.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

from hms.core.config import available_profiles
from hms.core.errors import ConfigError
from hms.core.paths import dagster_home, profile_dir, repo_root
from hms.profiles import load_profile

#: bounds of the sizes a user can ask for on the command line
SCALE_RANGE = (1, 8)
MAX_IMAGE_SIDE = 8192  # show-shelf: pixels on the longer side of the PNG
PORT_RANGE = (1, 65535)


def _dagster_home(profile_name: str) -> Path:
    """The profile's Dagster instance (created with its ``dagster.yaml`` on first use), or the one
    ``HMS_DAGSTER_HOME`` names (which must exist)."""
    from hms.core.io import atomic_write_text
    from hms.core.paths import instance_yaml

    home = dagster_home(profile_name)
    if os.environ.get("HMS_DAGSTER_HOME"):
        if not home.is_dir():
            raise ConfigError(f"HMS_DAGSTER_HOME={home}: not a directory; create it (mkdir -p {home}) "
                              f"or unset HMS_DAGSTER_HOME to use the profile's own instance (runs/<profile>/dagster)")
        return home
    home.mkdir(parents=True, exist_ok=True)
    want = instance_yaml(home)
    cfg = home / "dagster.yaml"
    if not cfg.exists() or cfg.read_text() != want:
        atomic_write_text(cfg, want)
    return home


def _instance(profile_name: str):
    from dagster import DagsterInstance

    home = _dagster_home(profile_name)
    os.environ["DAGSTER_HOME"] = str(home)
    os.chdir(repo_root())  # the repository's dagster.yaml (HMS_DAGSTER_HOME=repo root) has relative paths
    return DagsterInstance.from_config(str(home))


# --- failures: one line per root cause --------------------------------------------------------

_WRAPPERS = ("_RemoteTraceback", "RemoteTraceback")  # a worker's traceback text, attached as the cause
_ENV_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOENT}


def _is_config_error(qualname: str) -> bool:
    import importlib

    module, _, name = qualname.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module or "builtins"), name)
        return isinstance(cls, type) and issubclass(cls, ConfigError)
    except Exception:
        return False


def failure_summary(err) -> tuple[str, bool]:
    """One line for a Dagster ``SerializableErrorInfo`` chain: its root cause, without Dagster's
    wrappers or a worker's remote traceback, naming the shard and the file where known; and
    whether it is an input/environment problem the user fixes (exit 2) rather than a failure."""
    chain = []
    while err is not None:
        chain.append(err)
        err = err.cause
    if any(c.cls_name in ("DagsterExecutionInterruptedError", "KeyboardInterrupt") for c in chain):
        return ("interrupted (Ctrl-C or a signal); rerun the same command to go on: finished shards, models "
                "and epochs are kept"), False
    useful = [c for c in chain if c.cls_name not in _WRAPPERS and not c.cls_name.startswith("Dagster")] or chain
    root = useful[-1]
    first = (root.message.strip().splitlines() or [root.cls_name])[0]
    where = ""
    for c in useful[:-1]:
        m = re.match(r"(?:[\w.]+: )?shard (\S+) failed:", c.message.strip())
        if m:
            where = f"shard {m.group(1)}: "
    m = re.match(r"([\w.]+): (.*)", first)
    qualname, text = (m.group(1), m.group(2)) if m else (root.cls_name, first)
    if _is_config_error(qualname):
        return where + text, True
    if qualname in ("ValueError", "FileNotFoundError") and re.search(r" is corrupt \(|materialise .{0,40}first", text):
        return where + text, True  # hms.core.io / hms.core.npz: a damaged or missing file, named, with the fix
    m = re.match(r"\[Errno (\d+)\] (.*?)(?:: '(.*)')?$", text)
    if m:  # an OSError: name the file and the cause
        code, why, name = int(m.group(1)), m.group(2), m.group(3)
        line = f"{name}: {why}" if name else f"{why} (the writer did not name the file)"
        if code in (errno.ENOSPC, errno.EDQUOT):
            line += " (the disk is full: free space, then rerun; finished shards are reused)"
        return where + line, code in _ENV_ERRNOS
    return where + f"{qualname.rpartition('.')[2]}: {text}", False


def _console_logger():
    """Dagster's coloured console logger, without the failure events: their ~80-line stack
    traces bury the one line that matters, which ``hms run`` prints itself (DEBUG keeps them)."""
    import logging

    from dagster import Field, logger
    from dagster._utils.log import create_console_logger

    def keep(record: logging.LogRecord) -> bool:
        event = (getattr(record, "dagster_meta", None) or {}).get("dagster_event")
        if event is not None and event.is_failure:
            return False
        msg = str(record.msg)  # the steps a failure leaves unrun: one line each, no news
        return not ("Dependencies for step " in msg and msg.rstrip().endswith("Not executing."))

    @logger({"log_level": Field(str, is_required=False, default_value="INFO"),
             "name": Field(str, is_required=False, default_value="dagster")},
            description="console logger of hms run (failures are summarised by hms run)")
    def console(init_context):
        level = init_context.logger_config["log_level"]
        log = create_console_logger(init_context.logger_config["name"], level)
        if level != "DEBUG":
            log.addFilter(keep)
        return log

    return console


def cmd_run(args) -> int:
    from pipeline.definitions import ALL_ASSETS, ALL_CHECKS
    from pipeline.resources import HMSProfile

    profile = load_profile(args.profile)  # validate before any work starts
    if args.device:
        profile = profile.on_device(args.device)
    if profile.training.device == "cuda":  # no GPU: refused here, before the generation stages run
        import torch

        if not torch.cuda.is_available():
            asked = "--device cuda" if args.device else f"{profile.source}: training.device: cuda"
            raise ConfigError(f"{asked}: torch {torch.__version__} sees no CUDA device (torch.cuda.is_available() "
                              "is False); use cpu, or install a CUDA build of torch on a machine with a GPU")
    out_dir = profile.paths.root
    if args.select is not None:
        from dagster import AssetSelection

        from pipeline.definitions import defs

        names = ", ".join(a.key.to_user_string() for a in ALL_ASSETS)
        if not args.select.strip():
            raise ConfigError(f"--select {args.select!r}: empty selection; name assets ({names}) "
                              f"or leave --select out for all of them")
        try:
            keys = AssetSelection.from_string(args.select).resolve(defs.resolve_asset_graph())
        except Exception as e:
            why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ConfigError(f"--select {args.select!r}: not a valid asset selection ({why}); assets: {names}") from None
        if not keys:
            raise ConfigError(f"--select {args.select!r}: matches no asset; assets: {names}")
    os.environ["HMS_PROGRESS_BAR"] = "0" if args.no_progress else "1"
    log_level = args.log_level or ("INFO" if args.no_progress else "WARNING")
    selection = args.select  # None: everything
    print(f"hms run: profile {profile.name} ({profile.source}), selection {selection or 'all assets'}", file=sys.stderr)
    from dagster import Definitions, define_asset_job

    from pipeline.hooks import RUN_HOOKS

    job_name = "__ephemeral_asset_job__"  # what dagster.materialize names it
    run_defs = Definitions(
        jobs=[define_asset_job(name=job_name, selection=selection, hooks=RUN_HOOKS)],
        assets=[*ALL_ASSETS, *ALL_CHECKS],
        resources={"hms": HMSProfile(profile=profile.source, device=args.device or "")},
        loggers={"console": _console_logger()},
    )
    _dagster_home(profile.name)  # a bad HMS_DAGSTER_HOME stops here, before anything is written
    lock = _profile_lock(profile.name, args.wait)  # held until this process exits
    instance = _instance(profile.name)
    for run_id in fail_abandoned_runs(instance):
        print(f"hms run: run {run_id} was killed (its process is gone); marked failed", file=sys.stderr)
    from hms.core.forkserver import start
    from hms.core.home import keep_caches_inside

    keep_caches_inside(profile.name)  # before the fork server's imports (torch._dynamo makes its cache folder)
    # the workers' fork server imports its libraries while the first stage starts; torch and
    # MLflow only when a stage that trains or searches is selected
    learning = {"trained_models", "search_episodes"}
    start(learning=selection is None or any(k.to_user_string() in learning for k in keys))
    from hms.core.memory import freeze_long_lived

    freeze_long_lived()  # the imports and definitions: the hooks' collection after each step skips them
    result = run_defs.resolve_job_def(job_name).execute_in_process(
        instance=instance,
        run_config={"loggers": {"console": {"config": {"log_level": log_level}}}},
        raise_on_error=False,
        tags={"hms/profile": profile.name, **_process_tags()},
    )
    checks = [e.event_specific_data for e in result.all_events if e.event_type_value == "ASSET_CHECK_EVALUATION"]
    for e in result.all_events:
        if e.event_type_value == "ASSET_MATERIALIZATION":
            m = e.event_specific_data.materialization
            brief = {k: v.value for k, v in m.metadata.items()
                     if isinstance(v.value, (int, float)) or (isinstance(v.value, str) and len(v.value) < 60 and k != "path")}
            print(f"materialised {m.asset_key.to_user_string()}: " + ", ".join(f"{k}={v}" for k, v in brief.items()),
                  file=sys.stderr)
    for ev in checks:
        print(f"check {ev.asset_check_key.asset_key.to_user_string()}:{ev.asset_check_key.name}: "
              f"{'passed' if ev.passed else 'FAILED'}", file=sys.stderr)
    failed_checks = [ev for ev in checks if not ev.passed]
    for ev in failed_checks:
        md = ev.metadata.get("first_problems")
        if md is not None:
            print(md.value, file=sys.stderr)
    if not result.success:
        causes: dict[str, bool] = {}  # one line per distinct root cause, steps first
        failures = [e for e in result.all_events if e.is_failure and getattr(e.event_specific_data, "error", None)]
        for e in sorted(failures, key=lambda e: e.step_key is None):
            line, user_fixes = failure_summary(e.event_specific_data.error)
            line = f"{e.step_key}: {line}" if e.step_key else line
            if e.step_key is None and any(k.endswith(f": {line}") for k in causes):
                continue  # the run's failure repeats a step's
            causes.setdefault(line, user_fixes)
        for line in causes:
            print(f"hms: error: {line}", file=sys.stderr)
        print(f"hms run: FAILED (run {result.run_id}; its full log and stack traces are in `hms dev`, "
              f"or rerun with --log-level DEBUG)", file=sys.stderr)
        return 2 if causes and all(causes.values()) else 1
    if failed_checks:
        print(f"hms run: assets materialised but {len(failed_checks)} check(s) failed", file=sys.stderr)
        return 1
    print(f"hms run: done, outputs in {out_dir}/ (run {result.run_id})", file=sys.stderr)
    return 0


def _profile_lock(profile_name: str, wait: bool):
    """One ``hms run`` per profile at a time: an exclusive lock on ``runs/<profile>/.hms-run.lock``
    (released by the kernel when the process ends, however it ends). Another run of the profile
    is refused with its pid, or waited for with ``--wait``: two runs would interleave writes."""
    import fcntl

    d = profile_dir(profile_name)
    d.mkdir(parents=True, exist_ok=True)
    f = open(d / ".hms-run.lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "unknown"
        if not wait:
            f.close()
            raise ConfigError(f"another hms run of profile {profile_name} is running (pid {holder}); wait for it "
                              "to end or rerun with --wait") from None
        print(f"hms run: waiting for the running hms run of profile {profile_name} (pid {holder})", file=sys.stderr)
        fcntl.flock(f, fcntl.LOCK_EX)
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def _process_tags() -> dict[str, str]:
    """Tags naming the process that runs a run, so that a later ``hms run`` can tell a killed run
    (kill -9, a lost machine: Dagster never hears of its end) from one still going; the process
    that started it (a shell, a test runner) and the runs directory its outputs went to."""
    import socket

    from hms.core.paths import runs_dir

    return {"hms/host": socket.gethostname(), "hms/pid": str(os.getpid()), "hms/ppid": str(os.getppid()),
            "hms/runs": str(runs_dir().resolve())}


def _alive(pid: int) -> bool:
    from hms.core.forkserver import pid_exists

    if not pid_exists(pid):
        return False
    try:  # a reused pid: alive only if it is still an hms run
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        return b"hms" in cmdline or b"pipeline" in cmdline
    except OSError:
        return True


def fail_abandoned_runs(instance) -> list[str]:
    """Mark failed the runs of this instance that are still STARTED (or STARTING) but whose
    ``hms run`` process on this machine is gone; returns their ids. Runs without the process tags
    (launched otherwise, e.g. from ``hms dev``) are left to Dagster's own run monitoring."""
    from dagster import DagsterRunStatus, RunsFilter

    tags = _process_tags()
    gone = []
    runs = instance.get_runs(filters=RunsFilter(statuses=[DagsterRunStatus.STARTED, DagsterRunStatus.STARTING],
                                                tags={"hms/host": tags["hms/host"]}))
    for run in runs:
        pid = run.tags.get("hms/pid", "")
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            instance.report_run_failed(run, message=f"the hms run process ({pid}) is gone: killed or lost")
            gone.append(run.run_id)
    return gone


#: seconds a stopped viewer or server has to end after SIGINT before its whole group is killed
STOP_GRACE_S = 10.0


def _require_free_port(option: str, port: int) -> None:
    """A port that something already listens on, named before the server starts. The servers
    themselves found it only after their start-up: Rerun and MLflow with exit status 1 after their
    logs, and `dagster dev` not at all (its daemon and code server kept running, the UI nowhere;
    2026-12-22). SO_REUSEADDR as the servers set it: a port only lingering from a closed
    connection is free to them, and to this check."""
    import socket

    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as e:
            raise ConfigError(f"{option} {port}: 127.0.0.1:{port} is in use ({e.strerror}); "
                              f"choose a free port with {option}") from None


def _serve(cmd: list[str], env: dict[str, str], cwd: Path | None = None, grace: float = STOP_GRACE_S,
           stop_signal: int = signal.SIGINT) -> int:
    """Run a viewer or server until it ends or this process is told to stop (SIGINT, SIGTERM).

    It runs in its own process group (``dagster dev``'s webserver, daemon and code server, MLflow's
    workers): stopping sends SIGINT to the whole group, as Ctrl-C in a terminal does; whatever of
    the group still runs after ``grace`` seconds (or at a second signal) is killed, and so is
    whatever outlives the group's leader. A job started in the background inherits an ignored
    SIGINT: the child gets the default handler back. Returns 0 when stopped, else its status."""
    import time

    stops: list[float] = []
    procs: list[subprocess.Popen] = []

    def group(sig: int) -> bool:
        try:
            os.killpg(procs[0].pid, sig)
            return True
        except (IndexError, ProcessLookupError, PermissionError):
            return False

    def stop(signum, frame):
        stops.append(time.monotonic())
        group(stop_signal if len(stops) == 1 else signal.SIGKILL)

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}  # before the start: no orphan
    try:
        procs.append(subprocess.Popen(cmd, cwd=cwd, env=env, start_new_session=True,
                                      preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)))
        proc = procs[0]
        if stops:  # told to stop while it started
            group(stop_signal)
        while True:
            try:
                rc = proc.wait(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                if stops and time.monotonic() - stops[0] > grace:
                    group(signal.SIGKILL)
        # the leader is gone: the rest of its group (workers it did not wait for) goes too
        deadline = time.monotonic() + (grace if not stops else max(0.5, grace - (time.monotonic() - stops[0])))
        if group(signal.SIGTERM):
            while group(0) and time.monotonic() < deadline:
                time.sleep(0.1)
            group(signal.SIGKILL)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if stops:
        return 0
    return rc if rc >= 0 else 128 - rc


def cmd_dev(args) -> int:
    from hms.core.home import child_env

    root = repo_root()
    profile = load_profile(args.profile or os.environ.get("HMS_PROFILE") or "quick")
    _require_free_port("--port", args.port)
    env = dict(child_env(profile.name), DAGSTER_HOME=str(_dagster_home(profile.name)), HMS_PROFILE=profile.source)
    cmd = [sys.executable, "-m", "dagster", "dev", "-h", "127.0.0.1", "-p", str(args.port)]
    print(f"hms dev: Dagster UI of profile {profile.name} on http://127.0.0.1:{args.port} (instance {env['DAGSTER_HOME']}; "
          "Ctrl-C or SIGTERM stops it)", file=sys.stderr)
    return _serve(cmd, env, cwd=root)


def cmd_tables(args) -> int:

    profile = load_profile(args.profile)
    d = profile.paths.tables
    name = {"both": "tables.md", "1": "table1.md", "2": "table2.md"}[args.table]
    path = d / name
    asset = {"both": "paper_tables", "1": "table1", "2": "table2"}[args.table]
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: materialise {asset} first (hms run --profile {profile.name} "
                                f"--select '*{asset}')")
    from hms.core.shards import require_intact

    stem = {"both": "tables.md", "1": "table1.csv", "2": "table2.csv"}[args.table]  # whose record lists it
    require_intact(d / stem, f"rerun {asset} (hms run --profile {profile.name} --select {asset}) to write it again")
    print(path.read_text().rstrip())
    print(f"\n(CSV, LaTeX and Figure 4 beside it: {d})", file=sys.stderr)
    return 0


def cmd_mlflow(args) -> int:
    from hms.core.home import child_env
    from hms.learning.stage import mlflow_uri
    from hms.learning.tracking import confine_artifact_locations

    profile = load_profile(args.profile)
    _require_free_port("--port", args.port)
    uri = mlflow_uri(profile)
    folder = profile.paths.mlflow
    artifacts = (folder / "artifacts").resolve()
    if (folder / "mlflow.db").exists():  # a store made elsewhere or by an older hms: artifacts kept inside
        confine_artifact_locations(uri)
    # artifacts (and the proxy's destination, MLflow's ./mlartifacts) inside the store's folder,
    # which is also the working directory of the server: nothing relative lands elsewhere
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri, "--default-artifact-root",
           artifacts.as_uri(), "--artifacts-destination", artifacts.as_uri(), "--host", "127.0.0.1",
           "--port", str(args.port), "--workers", "1"]  # one user's UI: MLflow's 4 took 14.8 s to start, 1 took 8.6
    print(f"hms mlflow: MLflow UI of profile {profile.name} on http://127.0.0.1:{args.port} "
          "(Ctrl-C or SIGTERM stops it)", file=sys.stderr)
    # no job execution: MLflow's server would start two Huey consumers (GenAI jobs this store never
    # has), each importing MLflow, which held its stop until the grace ran out (12.0 s against 4.9 s)
    env = dict(child_env(profile.name), MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false")
    # SIGTERM, not Ctrl-C's SIGINT: uvicorn re-raises a SIGINT after its clean shutdown, and the
    # KeyboardInterrupt printed two tracebacks at every stop
    return _serve(cmd, env, cwd=folder, stop_signal=signal.SIGTERM)


def cmd_episodes(args) -> int:
    from hms.episodes.index import read_index

    profile = load_profile(args.profile)
    df = read_index(profile)
    if args.pair:
        want = set(args.pair)
        df = df[(df["row"] + " x " + df["column"]).isin(want)]
        if df.empty:
            raise ConfigError(f"--pair {', '.join(args.pair)}: no such pair in {profile.name}'s episodes "
                              "(pairs are 'row x column', e.g. 'hms x hms')")
    if args.logged:
        df = df[df["logged"]]
    print(f"{'episode':46s} {'actions':>7s} found  logged")
    for r in df.to_dict("records"):
        print(f"{r['episode']:46s} {r['actions']:7d} {'yes' if r['found'] else 'NO ':5s}  "
              f"{'yes' if r['logged'] else 'no'}")
    n_logged = int(df["logged"].sum())
    print(f"\n{len(df)} episode(s), {n_logged} logged; `hms replay --profile {profile.name} EPISODE` opens one",
          file=sys.stderr)
    return 0


def cmd_replay(args) -> int:
    from hms.core.home import private_home, rerun_env
    from hms.episodes.replay import resolve_recording, serve_recording, viewer_command, web_url

    profile = load_profile(args.profile)
    path = resolve_recording(profile, args.episode)
    if not args.web and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("no display for the native Rerun viewer: use --web (the web viewer on 127.0.0.1)")
    env = rerun_env(profile.name)  # analytics off, nothing written to the user's home
    if not args.web:
        print(f"hms replay: {path.name} in the Rerun viewer", file=sys.stderr)
        return _serve(viewer_command(path, False), env, cwd=private_home(profile.name))
    if args.rrd_port == args.port:
        raise ConfigError(f"--rrd-port {args.rrd_port}: the web viewer's --port; choose another")
    _require_free_port("--port", args.port)
    server, url = serve_recording(path, args.rrd_port, args.port)
    try:
        print(f"hms replay: {path.name} in Rerun's web viewer: {web_url(args.port, url)} "
              f"(the recording at {url}; Ctrl-C or SIGTERM stops it)", file=sys.stderr)
        return _serve(viewer_command(url, True, args.port), env, cwd=private_home(profile.name))
    finally:
        server.shutdown()
        server.server_close()


def cmd_profiles(args) -> int:
    bad = 0
    for name in available_profiles():
        try:
            p = load_profile(name)
            print(f"{name:8s} {p.generation.train_graphs:5d} train / {p.generation.test_graphs:4d} test graphs, "
                  f"objects: {p.objects.source:10s} {p.description}")
        except (ConfigError, OSError, ValueError) as e:  # one bad profile does not hide the others
            bad += 1
            print(f"{name:8s} INVALID: {e}")
    return 2 if bad else 0


def cmd_objects(args) -> int:
    from hms.objects.stage import load_library

    profile = load_profile(args.profile)
    lib = load_library(profile)
    rows = [
        {"id": m.id, "category": m.category, "description": m.description, "source": m.source,
         "licence": m.licence, "status": "imported", "procedural": m.procedural, "variant_of": m.variant_of}
        for m in sorted(lib.models, key=lambda m: (m.category, m.id))
    ] + [{"id": k, "category": None, "description": None, "source": None, "licence": None, "status": f"skipped: {why}"}
         for k, why in sorted(lib.skipped.items())]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    if args.markdown:
        print(_objects_markdown(lib))
        return 0
    for r in rows:
        print(f"{r['id']:28s} {str(r['category']):14s} {str(r['source']):11s} {r['status']:9s} {r['description']}")
    print(f"{len(lib)} models in {len(lib.by_category())} categories, {len(lib.skipped)} skipped ({lib.root})")
    return 0


def _load_house(profile, house_id: str):
    """One house of the dataset stage, every file it is read from named if it is corrupt."""
    from hms.core.io import read_record
    from hms.houses.plan import shard_path, shard_ranges
    from hms.world.scene_graph import House

    split = "test" if house_id.startswith("test") else "train"
    have = []
    for i, _ in enumerate(shard_ranges(profile, split)):
        path = shard_path(profile, "dataset", split, i)
        rows = read_record(path, lambda d: [(str(r["house"]), str(r["file"])) for r in d["houses"]], "dataset shard")
        for hid, file in rows:
            if hid == house_id:
                return read_record(profile.paths.stage("dataset", split) / Path(file).name, House.from_dict, "house")
            have.append(hid)
    raise ConfigError(f"--house {house_id!r}: no such house in the {split} split of profile {profile.name} "
                      f"(have {', '.join(sorted(have)[:5])}{', ...' if len(have) > 5 else ''})")


def cmd_show_shelf(args) -> int:
    from hms.vision.layers import draw_detections, load_shelf_layers, shelf_view

    profile = load_profile(args.profile)
    out = Path(args.out or "")
    if args.out is not None and (out.is_dir() or args.out.endswith(os.sep) or not out.name):
        raise ConfigError(f"--out {args.out}: is a directory; give a file name, e.g. --out {out / 'shelf.png'}")
    house = _load_house(profile, args.house)
    target = house.target or (house.candidate_targets[0] if house.candidate_targets else None)
    shelves = {s.id: (c, s) for c, s in house.shelves()}
    if args.shelf:
        if args.shelf not in shelves:
            raise ConfigError(f"house {house.id} has no shelf {args.shelf!r} (has {', '.join(shelves)})")
        c, shelf = shelves[args.shelf]
    else:
        c, shelf = next(((c, s) for c, s in shelves.values() if any(o.id == target for o in s.objects)),
                        next(iter(shelves.values())))
    layers_file = (shelf.render or {}).get("layers") if isinstance(shelf.render, (dict, type(None))) else None
    if not isinstance(layers_file, str):
        raise ConfigError(f"house {house.id}, shelf {shelf.id}: no render recorded in its dataset file: "
                          f"materialise the renders and dataset_split assets (hms run --profile {profile.name})")
    layers, _ = load_shelf_layers(profile.paths.root / layers_file)
    longest = max(layers.bay_depth.shape)
    max_scale = max(1, min(SCALE_RANGE[1], MAX_IMAGE_SIDE // longest))
    if args.scale > max_scale:
        raise ConfigError(f"--scale {args.scale}: must be from {SCALE_RANGE[0]} to {max_scale} for this profile's "
                          f"{longest}-pixel renders (the PNG is at most {MAX_IMAGE_SIDE} pixels on a side)")
    removed = frozenset(x.strip() for x in (args.remove or "").split(",") if x.strip())
    unknown = removed - set(layers.objects)
    if unknown:
        raise ConfigError(f"--remove: shelf {shelf.id} has no object(s) {sorted(unknown)}")
    view = shelf_view(profile, layers)
    labels = {o.id: o.class_label for o in shelf.objects}
    shown = target if any(o.id == target for o in shelf.objects) else None
    img = draw_detections(layers, view, labels, removed=removed, target=shown, scale=args.scale)
    out = Path(args.out or f"{house.id}_{shelf.id}.png")
    import io

    from hms.core.io import atomic_write_bytes

    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(out, buf.getvalue())
    print(f"{out}: {house.id} {c.label} ({c.prior}, {c.variant}) {shelf.slot}, {len(shelf.objects)} objects, "
          f"{len(view.detected(removed))} detected" + (f", target {shown} ({next(o.description for o in shelf.objects if o.id == shown)})"
                                                       if shown else ""))
    return 0


def _objects_markdown(lib) -> str:
    """docs/OBJECTS.md: every model with its source and licence, by category."""
    from collections import Counter

    from hms.objects.catalogue import load_sources

    sources = load_sources()
    models = sorted(lib.models, key=lambda m: (m.category, m.procedural, m.id))
    distinct = Counter(m.category for m in models if m.variant_of is None)
    real = Counter(m.category for m in models if m.variant_of is None and not m.procedural)
    out = ["# Object library", "",
           "Generated by `hms objects --profile quick --markdown` from `assets/objects/catalogue.csv` and the "
           "installed sources. Meshes are never copied into this repository; the import step reads them from the "
           "installed packages. Sizes are after normalisation (metres in the library, cm here). Visual meshes "
           "above `objects.max_visual_faces` triangles (4000) are decimated on import with their texture kept; "
           "a model the decimation would crumple keeps more (docs/BENCHMARKS.md).", "",
           f"{len(models)} models, {sum(distinct.values())} distinct (variants are recoloured or rescaled copies), "
           f"{sum(1 for m in models if m.procedural)} procedural; {len(lib.skipped)} skipped: "
           + (", ".join(f"`{k}` ({v})" for k, v in sorted(lib.skipped.items())) or "none") + ".", "",
           "## Sources and licences", "", "| source | install | licence |", "| --- | --- | --- |"]
    for name, spec in sources.items():
        lic = spec["licence"]
        if spec.get("archive_licences"):
            lic = "; ".join(f"{a}: {b}" for a, b in spec["archive_licences"].items())
        out.append(f"| {name} | `{spec['install']}` | {lic} |" if spec["install"] else f"| {name} | built in | {lic} |")
    out += ["", "## Per category", "", "| category | distinct | real | procedural fill |", "| --- | ---: | ---: | ---: |"]
    for c in sorted(distinct):
        out.append(f"| {c} | {distinct[c]} | {real[c]} | {distinct[c] - real[c]} |")
    out += ["", "## Models", "", "| id | category | description | source | size (cm) | licence | credit | notes |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    import re

    for m in models:
        size = " x ".join(f"{100 * v:.0f}" for v in m.extents)
        tag = "procedural" if m.procedural else (f"variant of `{m.variant_of}`" if m.variant_of else "")
        if "PROXY" in m.notes:
            tag = (tag + "; " if tag else "") + "proxy"
        credit = re.search(r"catalog id \S+ \('([^']+)', ([^)]+)\)", m.notes)
        credit = f"'{credit.group(1)}' by {credit.group(2)}" if credit else ""
        out.append(f"| `{m.id}` | {m.category} | {m.description} | {m.source} | {size} | {m.licence} | {credit} | {tag} |")
    return "\n".join(out)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: the option, what is allowed, where to read more."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def _int_in(lo: int, hi: int):
    """An argparse type: an integer from lo to hi (sizes a user can ask for are bounded)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer from {lo} to {hi}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be from {lo} to {hi}, got {value}")
        return value

    parse.__name__ = f"integer {lo}..{hi}"
    return parse


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="hms", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="materialise assets for a profile through Dagster")
    r.add_argument("--profile", default="quick", help="profile name (%s) or a YAML path; default quick" % ", ".join(available_profiles()))
    r.add_argument("--select", default=None,
                   help="Dagster asset selection, e.g. 'storage_layouts', 'object_library+' (default: all)")
    r.add_argument("--log-level", default=None, choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                   help="Dagster console log level (default WARNING with progress bars, INFO without); "
                   "the run's full log is in the Dagster UI either way")
    r.add_argument("--no-progress", action="store_true", help="no progress bars (log lines only)")
    r.add_argument("--wait", action="store_true",
                   help="if another hms run of the profile is running, wait for it (default: refuse)")
    r.add_argument("--device", choices=("cpu", "cuda"), default=None,
                   help="train the models and score Table I on this device (default: the profile's training.device, "
                   "cpu); the search runs on the CPU")
    r.set_defaults(fn=cmd_run)

    d = sub.add_parser("dev", help="start the Dagster UI (127.0.0.1) on the profile's instance")
    d.add_argument("--port", type=_int_in(*PORT_RANGE), default=3000,
                   help=f"port of the UI on 127.0.0.1, {PORT_RANGE[0]}..{PORT_RANGE[1]} (default 3000)")
    d.add_argument("--profile", default=None, help="profile the UI materialises with (default $HMS_PROFILE or quick)")
    d.set_defaults(fn=cmd_dev)

    p = sub.add_parser("profiles", help="list and validate the run profiles in assets/profiles/")
    p.set_defaults(fn=cmd_profiles)

    o = sub.add_parser("objects", help="list the object library of a profile")
    o.add_argument("--profile", default="quick")
    o.add_argument("--json", action="store_true", help="print a JSON list (keys id, category, description, source, status, ...)")
    o.add_argument("--markdown", action="store_true", help="print docs/OBJECTS.md (models, sources, licences)")
    o.set_defaults(fn=cmd_objects)
    t = sub.add_parser("tables", help="print Tables I and II of a profile (runs/<profile>/tables/)")
    t.add_argument("--profile", default="quick")
    t.add_argument("--table", choices=("both", "1", "2"), default="both", help="which table (default: both)")
    t.set_defaults(fn=cmd_tables)

    e = sub.add_parser("episodes", help="list a profile's search episodes and whether each was logged")
    e.add_argument("--profile", default="quick")
    e.add_argument("--pair", action="append", help="only this pair, 'row x column' (repeatable)")
    e.add_argument("--logged", action="store_true", help="only episodes with logs")
    e.set_defaults(fn=cmd_episodes)
    r = sub.add_parser("replay", help="open a search episode in the Rerun viewer (--web: the web viewer on 127.0.0.1)")
    r.add_argument("episode", help="an episode id (see `hms episodes`) or the path of its .rrd inside runs/")
    r.add_argument("--profile", default="quick")
    r.add_argument("--web", action="store_true", help="serve Rerun's web viewer on 127.0.0.1 and print its URL")
    r.add_argument("--port", type=_int_in(*PORT_RANGE), default=9090, help="web viewer port (default 9090)")
    r.add_argument("--rrd-port", type=_int_in(*PORT_RANGE), default=9876,
                   help="port the recording is served on, to the web viewer (default 9876)")
    r.set_defaults(fn=cmd_replay)

    m = sub.add_parser("mlflow", help="serve the MLflow UI of a profile's training runs on 127.0.0.1")
    m.add_argument("--profile", default="quick")
    m.add_argument("--port", type=_int_in(*PORT_RANGE), default=5000,
                   help=f"port on 127.0.0.1, {PORT_RANGE[0]}..{PORT_RANGE[1]} (default 5000)")
    m.set_defaults(fn=cmd_mlflow)

    sh = sub.add_parser("show-shelf", help="write a PNG of a shelf as the agent sees it (detections boxed, target marked)")
    sh.add_argument("--profile", default="quick")
    sh.add_argument("--house", required=True, help="house id, e.g. test_00000 (see runs/<profile>/dataset/index.json)")
    sh.add_argument("--shelf", default=None, help="shelf id (default: the shelf holding the target)")
    sh.add_argument("--remove", default=None, help="comma-separated object ids to remove first, e.g. o3,o7")
    sh.add_argument("--scale", type=_int_in(*SCALE_RANGE), default=2,
                    help=f"upscaling of the image, {SCALE_RANGE[0]}..{SCALE_RANGE[1]} (the PNG is at most "
                    f"{MAX_IMAGE_SIDE} pixels on a side; default 2)")
    sh.add_argument("--out", default=None, help="output PNG (default <house>_<shelf>.png)")
    sh.set_defaults(fn=cmd_show_shelf)
    return ap


def _one_line(text: str) -> str:
    """A message on one line: a refusal is one line on stderr, whatever the text it quotes."""
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (ConfigError, FileNotFoundError, ValueError) as e:  # bad config, missing or corrupt files
        print(f"hms: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:  # cannot write (a full disk, no permission): name the file and the cause
        name = f"{e.filename}: " if e.filename else ""
        print(f"hms: error: {_one_line(f'{name}{e.strerror or e}')}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
