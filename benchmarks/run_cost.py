"""What a whole ``hms run`` from nothing costs with this code against an earlier commit's, back to
back.

    python benchmarks/run_cost.py --ref d0286fe [--profile ci] [--rounds 2]

Each side runs ``hms run --profile P --no-progress`` with its own code (``PYTHONPATH``: a ``git
worktree`` of ``--ref`` under ``runs/``, and this working tree as it is) in an empty temporary
``HMS_RUNS`` with its own Dagster instance. Rounds alternate old, new, old, new... so that the
machine's drift affects both sides alike.

Prints a Markdown table: per round and side the wall time and the CPU seconds the machine was busy
meanwhile (``/proc/stat``: user, nice, system, irq and softirq of every process, so run it on an
otherwise quiet machine), their means and the ratios new / old; whether the two sides' outputs
have the same bytes (``hms.contents``: every file but those it lists as varying by nature); and
the reference workloads before and after (``benchmarks/references.py``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))


def busy_cpu_seconds() -> float:
    """Seconds of CPU the whole machine has been busy since boot (Linux ``/proc/stat``)."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    user, nice, system, _idle, _iowait, irq, softirq = (int(v) for v in fields[:7])
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


def run(tree: Path, profile: str, runs: Path) -> tuple[float, float]:
    """(wall s, busy CPU s) of one whole ``hms run`` of ``profile`` with ``tree``'s code into ``runs``."""
    runs.mkdir(parents=True)
    (runs / "dagster_home").mkdir()
    env = dict(os.environ, PYTHONPATH=str(tree), HMS_RUNS=str(runs), HMS_DAGSTER_HOME=str(runs / "dagster_home"))
    env.pop("HMS_ROOT", None)
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--profile", profile, "--no-progress", "--log-level", "ERROR"]
    cpu0, t0 = busy_cpu_seconds(), time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, busy_cpu_seconds() - cpu0
    if p.returncode != 0:
        sys.exit(f"hms run failed in {tree}:\n{p.stderr[-3000:]}")
    return wall, cpu


def compare(sides: dict[str, Path], profile: str, rounds: int, work: Path) -> tuple[list, dict]:
    """Rounds of one run per side, alternating: ([(round, side, wall s, busy CPU s)], {side: round
    0's outputs as hms.contents reads them})."""
    from hms.contents import run_contents

    rows: list[tuple[int, str, float, float]] = []
    outputs: dict[str, dict] = {}
    for r in range(rounds):
        for k, tree in sides.items():
            runs = work / k / f"round{r}"
            wall, cpu = run(tree, profile, runs)
            rows.append((r, k, wall, cpu))
            print(f"round {r} {k}: {wall:.1f} s wall, {cpu:.1f} CPU s", file=sys.stderr)
            if r == 0:
                outputs[k] = run_contents(runs / profile)
            subprocess.run(["rm", "-rf", str(runs)])
    return rows, outputs


def main() -> None:
    from commits import comparison_arguments, scratch_dir, this_code, worktree_of
    from references import reference_readings

    args = comparison_arguments(__doc__, profile="ci", rounds=2)
    if not Path("/proc/stat").exists():
        sys.exit("run_cost.py: needs Linux's /proc/stat to count the machine's busy CPU seconds")

    from hms.contents import differences

    before = reference_readings()
    work = scratch_dir(".hms_run_cost_")
    try:
        with worktree_of(args.ref, work / "old") as old_tree:
            rows, outputs = compare({"old": old_tree, "new": ROOT}, args.profile, args.rounds, work)
        after = reference_readings()
        print(f"\n`hms run --profile {args.profile}` from nothing, new = {this_code()}, "
              f"old = {args.ref}; {args.rounds} round(s), {os.cpu_count()} cores\n")
        print("| round | side | wall s | busy CPU s |\n| ---: | --- | ---: | ---: |")
        for r, k, wall, cpu in rows:
            print(f"| {r} | {k} | {wall:.1f} | {cpu:.1f} |")

        def mean(side: str, i: int) -> float:
            xs = [row[i] for row in rows if row[1] == side]
            return sum(xs) / len(xs)

        for i, what in ((2, "wall"), (3, "busy CPU")):
            o, n = mean("old", i), mean("new", i)
            print(f"\nmean {what}: old {o:.1f} s, new {n:.1f} s, new / old {n / o:.2f}", end="")
        diff = differences(outputs["old"], outputs["new"])
        print(f"\n\noutputs of round 0: {len(outputs['new'])} files, "
              + ("the same bytes" if not diff else f"{len(diff)} differ: {', '.join(diff[:10])}"))
        print(f"\nreferences before: {json.dumps(before)}; after: {json.dumps(after)}")
    finally:
        subprocess.run(["rm", "-rf", str(work)])


if __name__ == "__main__":
    main()
