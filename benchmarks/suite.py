"""Where the test suite's time goes: `make test`'s pytest, timed, with the CPU of every process.

    python benchmarks/suite.py [--tree DIR] [--workers 4] [--per-test] [--out F.json] [-- PYTEST ARGS]

Runs the suite as ``make test`` does (``pytest -q -n WORKERS --maxschedchunk 2``, the workers as
the Makefile counts them; not its Chromium install) with ``--tree``'s code (``PYTHONPATH``,
working directory), and meanwhile reads from ``/proc`` every 0.2 s each process's own CPU
seconds (user + system) with its command line and parent. Prints one JSON line: the wall time,
pytest's summary and exit status, the machine's busy CPU seconds and its idle and stolen shares
(``/proc/stat``, so run it on an otherwise quiet machine), the CPU by kind of process (below),
and the benchmarks' references before and after (``benchmarks/references.py``). ``--per-test``
adds each test's wall and CPU (its xdist worker's own, and that of the children it waited for;
the fork servers' children are not among them: they count under their servers) and prints the
longest, and the machine's busy CPU seconds during the test (``/proc/stat``): with ``--workers
0`` (the tests one after another, in pytest's own process, no xdist: the kind "pytest" below
holds them) that is what the test cost, its fork servers' children, subprocesses and browsers
included, with this benchmark's own reading of ``/proc`` and anything else the machine ran
meanwhile (so run it on a quiet machine). ``--out`` keeps every process's reading.

The kinds (by command line; a process that lived less than one reading is missed, hence the
sum under the machine's busy CPU): the xdist workers (the tests run in them, the session's ci
run among them); the fork servers (their preload) and their children (the stages' shard
workers, training processes, search workers); the ``hms`` subprocesses (``python -m
pipeline.cli``); the tests' ``python -c`` scripts; Chromium; Rerun; Dagster's and MLflow's
servers; the rest.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")


# --- the per-test plugin (``-p suite``, under ``--per-test``) ---------------------------------

def _own_cpu(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


try:
    import pytest

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        """One JSON line a test into ``$HMS_SUITE_TESTS/<worker>.jsonl``: set-up, call and tear-down."""
        folder = os.environ.get("HMS_SUITE_TESTS")
        t, own, kids = time.monotonic(), _own_cpu(resource.RUSAGE_SELF), _own_cpu(resource.RUSAGE_CHILDREN)
        busy = machine_cpu()["busy"]
        yield
        if folder:
            row = {"test": item.nodeid, "wall_s": round(time.monotonic() - t, 2),
                   "cpu_s": round(_own_cpu(resource.RUSAGE_SELF) - own, 2),
                   "children_cpu_s": round(_own_cpu(resource.RUSAGE_CHILDREN) - kids, 2),
                   "machine_busy_s": round(machine_cpu()["busy"] - busy, 2)}
            with open(Path(folder) / f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
except ImportError:  # the benchmark itself needs no pytest
    pass


# --- the machine and its processes --------------------------------------------------------------

def machine_cpu() -> dict[str, float]:
    """The machine's CPU seconds since boot (``/proc/stat``): busy (user, nice, system, irq,
    softirq), idle (with iowait) and stolen by the host."""
    v = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:9]]
    return {"busy": (v[0] + v[1] + v[2] + v[5] + v[6]) / TICK, "idle": (v[3] + v[4]) / TICK, "steal": v[7] / TICK}


class ProcessSampler(threading.Thread):
    """Every ``every`` s, each process's CPU seconds since the sampler started (a process started
    later: since its start), keyed by (pid, start time) so that a reused pid is another process;
    the command line and parent as first seen."""

    def __init__(self, every: float = 0.2) -> None:
        super().__init__(daemon=True)
        self.every, self.procs, self._stop_event = every, {}, threading.Event()

    def run(self) -> None:
        me, first = os.getpid(), True
        while not self._stop_event.is_set():
            for d in os.listdir("/proc"):
                if not d.isdigit() or int(d) == me:
                    continue
                try:
                    stat = Path(f"/proc/{d}/stat").read_text()
                    f = stat[stat.rindex(")") + 2:].split()
                    key = (int(d), int(f[19]))
                    p = self.procs.get(key)
                    if p is None:
                        cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                        p = self.procs[key] = {"pid": int(d), "ppid": int(f[1]), "cmd": cmd[:300]}
                        # a process older than the run (a kernel thread, a shell) counts from now
                        p["before_s"] = (int(f[11]) + int(f[12])) / TICK if first else 0.0
                    p["cpu_s"] = round((int(f[11]) + int(f[12])) / TICK - p["before_s"], 2)
                except (OSError, ValueError, IndexError):
                    continue  # gone meanwhile
            first = False
            self._stop_event.wait(self.every)

    def stop(self) -> list[dict]:
        self._stop_event.set()
        self.join()
        return list(self.procs.values())


def kind(p: dict, by_pid: dict[int, dict]) -> str:
    """What a process was (the module docstring's kinds)."""
    cmd = p["cmd"]
    if "multiprocessing.forkserver import main" in cmd:
        parent = by_pid.get(p["ppid"], {}).get("cmd", "")
        return "fork servers' children" if "multiprocessing.forkserver import main" in parent else "fork servers"
    if "chrom" in cmd:
        return "chromium"
    if "exec(eval(sys.stdin.readline()))" in cmd:
        return "xdist workers"
    if "pipeline.cli" in cmd or re.search(r"bin/hms\b", cmd):
        return "hms subprocesses"
    if "rerun" in cmd:
        return "rerun"
    if "dagster" in cmd:
        return "dagster servers"
    if "mlflow" in cmd or "gunicorn" in cmd or "uvicorn" in cmd:
        return "mlflow servers"
    if "-m pytest" in cmd:
        return "pytest"
    if " -c " in cmd:
        return "python -c scripts"
    return "other"


def default_workers() -> int:
    """``make test``'s: two per core, at most 4."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return min(4, 2 * cores)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", type=Path, default=REPO, help="the checkout whose tests run (default: this one)")
    ap.add_argument("--workers", type=int, default=default_workers(),
                    help="xdist workers (default: make test's); 0: no xdist, for each test's whole CPU")
    ap.add_argument("--per-test", action="store_true", help="each test's wall and CPU, the longest printed")
    ap.add_argument("--out", type=Path, help="a JSON file for every process's reading (and every test's)")
    ap.add_argument("pytest_args", nargs="*", help="more pytest arguments, after --")
    args = ap.parse_args()
    tree = args.tree.resolve()
    if not (tree / "tests" / "conftest.py").is_file():
        ap.error(f"--tree {tree}: no tests/conftest.py there (give a checkout of this project)")
    if args.workers < 0:
        ap.error(f"--workers {args.workers}: give 0 (no xdist: one test after another) or more")
    sys.path.insert(0, str(REPO / "benchmarks"))
    from references import reference_readings

    before = reference_readings()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="suite-bench-") as tmp:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), str(REPO / "benchmarks")]))
        xdist = ["-n", str(args.workers), "--maxschedchunk", "2"] if args.workers else []
        cmd = [sys.executable, "-m", "pytest", "-q", *xdist, "-p", "no:cacheprovider", *args.pytest_args]
        if args.per_test:
            env["HMS_SUITE_TESTS"] = tmp
            cmd += ["-p", "suite"]
        sampler = ProcessSampler()
        m0, t0 = machine_cpu(), time.monotonic()
        sampler.start()
        proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
        wall, m1 = time.monotonic() - t0, machine_cpu()
        procs = sampler.stop()
        tests = [json.loads(line) for f in sorted(Path(tmp).glob("*.jsonl")) for line in f.read_text().splitlines()]
    after = reference_readings()
    by_pid = {p["pid"]: p for p in procs}
    groups: dict[str, float] = {}
    for p in procs:
        k = kind(p, by_pid)
        groups[k] = groups.get(k, 0.0) + p.get("cpu_s", 0.0)
    spent = {k: m1[k] - m0[k] for k in m0}
    total = sum(spent.values()) or 1.0
    lines = proc.stdout.strip().splitlines()
    summary = next((line.strip("= ") for line in reversed(lines) if re.search(r"\d+ (passed|failed)", line)),
                   lines[-1] if lines else "")
    result = {
        "tree": str(tree), "commit": commit, "workers": args.workers, "wall_s": round(wall, 1), "exit": proc.returncode,
        "summary": summary, "busy_cpu_s": round(spent["busy"], 1),
        "idle_pct": round(100 * spent["idle"] / total, 1), "steal_pct": round(100 * spent["steal"] / total, 1),
        "cpu_s_by_kind": {k: round(v, 1) for k, v in sorted(groups.items(), key=lambda kv: -kv[1])},
        "processes": len(procs), "references_before": before, "references_after": after,
    }
    if args.per_test:
        cost = (lambda t: t["machine_busy_s"]) if not args.workers else (lambda t: t["cpu_s"] + t["children_cpu_s"])
        longest = sorted(tests, key=lambda t: -cost(t))[:15]
        result["longest_tests_by_cpu"] = longest
    if args.out:
        part = args.out.with_name(args.out.name + ".part")
        part.write_text(json.dumps({**result, "every_process": procs, "every_test": tests}, indent=1))
        part.replace(args.out)
    print(json.dumps(result), flush=True)
    if proc.returncode not in (0, 1):  # 1: some tests failed (in the summary); else pytest itself did not run
        sys.exit(f"benchmarks/suite.py: pytest exited {proc.returncode}:\n{(proc.stdout + proc.stderr)[-3000:]}")


if __name__ == "__main__":
    main()
