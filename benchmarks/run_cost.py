"""What a whole ``hms run`` from nothing costs with this code against an earlier commit's, back to
back.

    python benchmarks/run_cost.py --ref d0286fe [--profile ci] [--rounds 2] [--again]

Each side runs ``hms run --profile P --no-progress`` with its own code (``PYTHONPATH``: a ``git
worktree`` of ``--ref`` under ``runs/``, and this working tree as it is) in an empty temporary
``HMS_RUNS`` with its own Dagster instance. Rounds alternate old, new, old, new... so that the
machine's drift affects both sides alike. With ``--again``, each run from nothing is followed by
the same command once more on its finished outputs (every shard and model reused: what a user's
second ``hms run``, or a test's, costs), timed apart.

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


def run(tree: Path, profile: str, runs: Path, fresh: bool = True) -> tuple[float, float]:
    """(wall s, busy CPU s) of one whole ``hms run`` of ``profile`` with ``tree``'s code into ``runs``
    (an empty folder when ``fresh``, else the finished run there)."""
    if fresh:
        runs.mkdir(parents=True)
        (runs / "dagster_home").mkdir()
    env = dict(os.environ, PYTHONPATH=str(tree), HMS_RUNS=str(runs), HMS_DAGSTER_HOME=str(runs / "dagster_home"))
    env.pop("HMS_ROOT", None)
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--profile", profile, "--no-progress", "--log-level", "ERROR"]
    from suite import machine_cpu  # the machine's busy CPU seconds (/proc/stat), as the suite's benchmark reads them

    cpu0, t0 = machine_cpu()["busy"], time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, machine_cpu()["busy"] - cpu0
    if p.returncode != 0:
        sys.exit(f"hms run failed in {tree}:\n{p.stderr[-3000:]}")
    return wall, cpu


def compare(sides: dict[str, Path], profile: str, rounds: int, work: Path, again: bool = False) -> tuple[list, dict]:
    """Rounds of one run per side, alternating (and with ``again`` the same run once more on its
    outputs): ([(round, side, what, wall s, busy CPU s)], {side: the outputs of round 0's run from
    nothing as hms.contents reads them})."""
    from hms.contents import run_contents

    rows: list[tuple[int, str, str, float, float]] = []
    outputs: dict[str, dict] = {}
    for r in range(rounds):
        for k, tree in sides.items():
            runs = work / k / f"round{r}"
            for what in ("from nothing", "again")[: 2 if again else 1]:
                wall, cpu = run(tree, profile, runs, fresh=what == "from nothing")
                rows.append((r, k, what, wall, cpu))
                print(f"round {r} {k} {what}: {wall:.1f} s wall, {cpu:.1f} CPU s", file=sys.stderr)
                if r == 0 and what == "from nothing":  # the outputs compared: those of the run from nothing
                    outputs[k] = run_contents(runs / profile)
            subprocess.run(["rm", "-rf", str(runs)])
    return rows, outputs


def main() -> None:
    from commits import comparison_arguments, scratch_dir, this_code, worktree_of
    from references import reference_readings

    args = comparison_arguments(__doc__, profile="ci", rounds=2,
                                flags={"--again": "each run then once more on its finished outputs, timed apart"})
    if not Path("/proc/stat").exists():
        sys.exit("run_cost.py: needs Linux's /proc/stat to count the machine's busy CPU seconds")

    from hms.contents import differences

    before = reference_readings()
    work = scratch_dir(".hms_run_cost_")
    try:
        with worktree_of(args.ref, work / "old") as old_tree:
            rows, outputs = compare({"old": old_tree, "new": ROOT}, args.profile, args.rounds, work, args.again)
        after = reference_readings()
        print(f"\n`hms run --profile {args.profile}` from nothing{' (and again)' if args.again else ''}, "
              f"new = {this_code()}, old = {args.ref}; {args.rounds} round(s), {os.cpu_count()} cores\n")
        print("| round | side | run | wall s | busy CPU s |\n| ---: | --- | --- | ---: | ---: |")
        for r, k, what, wall, cpu in rows:
            print(f"| {r} | {k} | {what} | {wall:.1f} | {cpu:.1f} |")

        def mean(side: str, what: str, i: int) -> float:
            xs = [row[i] for row in rows if row[1] == side and row[2] == what]
            return sum(xs) / len(xs)

        for what in sorted({row[2] for row in rows}, reverse=True):
            for i, measure in ((3, "wall"), (4, "busy CPU")):
                o, n = mean("old", what, i), mean("new", what, i)
                print(f"\nmean {measure}, {what}: old {o:.1f} s, new {n:.1f} s, new / old {n / o:.2f}", end="")
        diff = differences(outputs["old"], outputs["new"])
        print(f"\n\noutputs of round 0: {len(outputs['new'])} files, "
              + ("the same bytes" if not diff else f"{len(diff)} differ: {', '.join(diff[:10])}"))
        print(f"\nreferences before: {json.dumps(before)}; after: {json.dumps(after)}")
    finally:
        subprocess.run(["rm", "-rf", str(work)])


if __name__ == "__main__":
    main()
