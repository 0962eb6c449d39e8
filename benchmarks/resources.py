"""Peak memory per process and disk use per stage of one ``hms run`` (docs/BENCHMARKS.md).

    python benchmarks/resources.py --profile paper [--out resources.json] [-- extra hms run args]

Runs ``hms run --profile P --no-progress --log-level DEBUG`` and samples, once a second, the
resident set (RSS) of every process in its tree (psutil): the ``hms run`` process itself (Dagster,
the assets' own work: training, Table I, checks), the fork server (:mod:`hms.core.forkserver`)
and the shard workers and training processes it forks. The whole tree is given two ways: the
RSS summed, which counts a page that several
processes share (the libraries each maps, the crop store the image models map,
:mod:`hms.learning.crops`) once per process; and the PSS summed (proportional set size, from
``/proc/<pid>/smaps_rollup``), which splits each shared page among the processes that map it, so
that the sum is the memory the tree occupies. Each sample is
put under the Dagster step running at the time (read from the run's log lines, "Started execution
of step"), so the table says per stage how much memory the main process and each worker held at
most. After the run, disk use per stage folder of ``runs/<profile>/`` (``du``-style: the bytes of
the files). A 1 s sample can miss a peak shorter than a second; the figures are lower bounds.

Prints a Markdown table and writes the raw numbers to ``--out`` (JSON), with, per stage, the
PSS of each kind of process (main, server, workers, each worker) in the sample where the tree
peaked: which processes make the peak.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
STEP = re.compile(r'Started execution of step "([A-Za-z0-9_]+)"')


def _kind(p: psutil.Process, main_pid: int) -> str:
    if p.pid == main_pid:
        return "main"
    try:
        cmd = " ".join(p.cmdline())
    except psutil.Error:
        return "other"
    if "resource_tracker" in cmd:
        return "other"
    if "forkserver" in cmd and p.ppid() == main_pid:
        return "server"  # the fork server (hms.core.forkserver): its workers are its children
    if "spawn_main" in cmd or "forkserver" in cmd:
        return "worker"
    return "other"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--interval", type=float, default=1.0)
    ap.add_argument("rest", nargs="*", help="more arguments for hms run (after --)")
    args = ap.parse_args()

    hms = Path(sys.executable).with_name("hms")
    cmd = [str(hms), "run", "--profile", args.profile, "--no-progress", "--log-level", "DEBUG", *args.rest]
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    stage = {"name": "start-up"}
    stage_start: dict[str, float] = {"start-up": 0.0}
    log_tail: list[str] = []

    def read_log() -> None:
        for line in proc.stdout:
            sys.stdout.write(line)
            log_tail.append(line)
            del log_tail[:-50]
            m = STEP.search(line)
            if m:
                stage["name"] = m.group(1)
                stage_start.setdefault(m.group(1), time.time() - t0)

    reader = threading.Thread(target=read_log, daemon=True)
    reader.start()
    main_proc = psutil.Process(proc.pid)
    # per stage: the peak RSS of the main process, the peak of any one worker, the peak of the
    # whole tree (their sum at one instant) and the most workers seen at once
    peaks: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    breakdowns: dict[str, dict] = {}  # per stage: the PSS of each kind of process at the tree's peak

    def save(extra: dict) -> None:  # also while running: an interrupted run keeps what it measured
        if args.out:
            tmp = args.out.with_name(args.out.name + ".tmp")
            tmp.write_text(json.dumps({"profile": args.profile, "command": cmd, "interval_s": args.interval,
                                       "stage_start_s": {k: round(v, 1) for k, v in stage_start.items()},
                                       "peaks_bytes": {k: dict(v) for k, v in peaks.items()},
                                       "tree_peak_pss_by_kind_bytes": breakdowns, **extra}, indent=2) + "\n")
            tmp.replace(args.out)

    last_save = time.time()
    while proc.poll() is None:
        try:
            procs = [main_proc, *main_proc.children(recursive=True)]
        except psutil.Error:
            break
        total, total_pss, workers = 0, 0, 0
        by_kind: dict[str, float] = defaultdict(float)  # PSS per kind of process in this sample
        worker_pss: list[int] = []
        s = peaks[stage["name"]]
        for p in procs:
            try:
                mem = p.memory_full_info()  # rss, and pss from /proc/<pid>/smaps_rollup
            except psutil.Error:
                continue
            kind = _kind(p, proc.pid)
            total += mem.rss
            total_pss += mem.pss
            by_kind[kind] += mem.pss
            if kind == "worker":
                worker_pss.append(mem.pss)
            workers += kind == "worker"
            key = f"{kind}_peak_rss"
            s[key] = max(s[key], mem.rss)
        s["tree_peak_rss"] = max(s["tree_peak_rss"], total)
        if total_pss > s["tree_peak_pss"]:  # what the tree held at its peak, process kind by kind
            s["tree_peak_pss"] = total_pss
            breakdowns[stage["name"]] = {**by_kind, "each_worker": sorted(worker_pss, reverse=True)}
        s["workers_at_once"] = max(s["workers_at_once"], workers)
        if time.time() - last_save > 30:
            save({"running": True, "elapsed_s": round(time.time() - t0, 1)})
            last_save = time.time()
        time.sleep(args.interval)
    rc = proc.wait()
    reader.join(timeout=10)
    wall = time.time() - t0

    from hms.core.paths import profile_dir

    out_dir = profile_dir(args.profile)
    disk = {}
    for d in sorted(p for p in out_dir.iterdir() if p.is_dir()):
        disk[d.name] = sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
    save({"returncode": rc, "wall_seconds": round(wall, 1), "disk_bytes": disk})

    mb = 1 << 20
    print(f"\nhms run --profile {args.profile}: exit {rc}, {wall / 60:.1f} min wall, sampled every {args.interval:g} s\n")
    print("| stage | starts at (min) | main process peak MB | fork server peak MB | one worker peak MB | workers | "
          "whole tree peak, RSS summed MB | whole tree peak, PSS MB |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, s in peaks.items():
        print(f"| {name} | {stage_start.get(name, 0) / 60:.1f} | {s.get('main_peak_rss', 0) / mb:.0f} | "
              f"{s.get('server_peak_rss', 0) / mb:.0f} | "
              f"{s.get('worker_peak_rss', 0) / mb:.0f} | {int(s.get('workers_at_once', 0))} | "
              f"{s.get('tree_peak_rss', 0) / mb:.0f} | {s.get('tree_peak_pss', 0) / mb:.0f} |")
    print("\n| folder of runs/%s | disk MB |" % args.profile)
    print("| --- | ---: |")
    for name, b in disk.items():
        print(f"| {name}/ | {b / mb:.1f} |")
    print(f"| all | {sum(disk.values()) / mb:.1f} |")
    if rc != 0:
        print("".join(log_tail[-10:]), file=sys.stderr)
        sys.exit(rc)


if __name__ == "__main__":
    main()
