"""What `hms replay --web` costs while a browser shows the episode.

    python benchmarks/replay.py [--profile ci] [--episode ID] [--tree DIR] [--warm 30] [--seconds 20]

Starts ``hms replay --web`` of ``--tree``'s code (default: this repository) on the profile's runs
(``HMS_RUNS`` or runs/), opens the printed address in a headless Chromium (Debian's
``chromium``), waits ``--warm`` seconds for the viewer to load, then reads from ``/proc`` the CPU
seconds of two groups over ``--seconds``: ``hms replay`` with every process it started (the
``rerun`` viewer server), and Chromium's. Prints one JSON line with the references read before.
Run it from two trees to compare two commits: the same episode and machine, one after the other.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
REPO = Path(__file__).resolve().parents[1]


def _cpu_of(pids: set[int]) -> float:
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError):
            pass
    return total


def _tree(root: int) -> set[int]:
    """``root`` and its living descendants (whatever session or group they moved to)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        out.add(pid)
        todo.extend(children.get(pid, []))
    return out


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="ci")
    ap.add_argument("--episode", help="an episode id (default: the first logged one)")
    ap.add_argument("--tree", type=Path, default=REPO, help="the checkout whose `hms replay` runs")
    ap.add_argument("--warm", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("benchmarks/replay.py: no chromium on PATH (apt-get install chromium)")
    from references import reference_readings

    from hms.episodes.index import read_index
    from hms.profiles import load_profile

    refs = reference_readings()
    episode = args.episode or str(next(iter(read_index(load_profile(args.profile)).query("logged")["episode"])))
    web, rrd = _free_port(), _free_port()
    # the file's port; a tree from before the recording was served over HTTP names Rerun's gRPC port
    port_option = "--rrd-port" if "--rrd-port" in (args.tree / "pipeline" / "cli.py").read_text() else "--grpc-port"
    env = dict(os.environ, PYTHONPATH=str(args.tree.resolve()))
    with tempfile.TemporaryDirectory(prefix="replay-bench-") as tmp:
        log = Path(tmp) / "replay.log"
        with log.open("w") as out:
            hms = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "replay", "--profile", args.profile, "--web",
                                    episode, "--port", str(web), port_option, str(rrd)], stderr=out, stdout=out,
                                   env=env, cwd=args.tree, start_new_session=True)
        browser = None
        try:
            deadline = time.monotonic() + 60
            while "?url=" not in log.read_text() and time.monotonic() < deadline and hms.poll() is None:
                time.sleep(0.2)
            url = next((w for w in log.read_text().split() if "/?url=" in w), None)
            if url is None:
                sys.exit(f"benchmarks/replay.py: hms replay printed no address:\n{log.read_text()[-2000:]}")
            browser = subprocess.Popen([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                        f"--user-data-dir={tmp}/chromium", "--window-size=1600,1000", url],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                       env=dict(os.environ, TMPDIR=tmp))  # its temporaries go with tmp
            time.sleep(args.warm)
            a = (_cpu_of(_tree(hms.pid)), _cpu_of(_tree(browser.pid)))
            time.sleep(args.seconds)
            b = (_cpu_of(_tree(hms.pid)), _cpu_of(_tree(browser.pid)))
        finally:
            for p in (browser, hms):
                if p is not None and p.poll() is None:
                    os.killpg(p.pid, signal.SIGINT if p is hms else signal.SIGKILL)
                    p.wait(timeout=30)
    print(json.dumps({"tree": str(args.tree), "episode": episode, "seconds": args.seconds,
                      "hms_replay_cpu_s": round(b[0] - a[0], 2), "chromium_cpu_s": round(b[1] - a[1], 2), **refs}))


if __name__ == "__main__":
    main()
