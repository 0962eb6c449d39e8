"""What the search stage costs with this code against an earlier commit's, back to back, on the
same finished run.

    python benchmarks/search_cost.py --ref 27098d6 [--profile quick] [--rounds 1]

``runs/<profile>`` must hold a finished run (its dataset, text caches and trained models). Each
side runs ``hms run --profile P --select search_episodes`` with its own code (``PYTHONPATH``: a
``git worktree`` of ``--ref`` under ``runs/``, and this working tree as it is), in a temporary
``HMS_RUNS`` whose generation and model folders are hard links to ``runs/<profile>``'s (nothing
there is written: the stage writes ``search/`` only, and its text caches by a rename) and its own
Dagster instance. Rounds alternate old, new, old, new... so that the machine's drift affects both.

Prints a Markdown table: the search's worker seconds (the shards' ``seconds``, summed), its
parts (the episodes of the policy pairs whose object policy is a trained model, of the other
pairs, and the writing of the episode logs), the stage's wall time, and the ratio new / old;
then how many episodes differ between the sides (actions, or an action's score by more than
1e-6), and the reference workloads before and after.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
SHARED = ("dataset", "features", "layouts", "models", "objects", "placements", "renders")
MODEL_COLUMNS = ("hms", "context_vector")  # object policies that are trained models


def run(tree: Path, profile: str, source: Path, runs: Path) -> tuple[float, Path]:
    target = runs / profile
    target.mkdir(parents=True)
    for part in SHARED:
        if (source / part).exists():
            subprocess.run(["cp", "-al", str(source / part), str(target / part)], check=True)
    env = dict(os.environ, PYTHONPATH=str(tree), HMS_RUNS=str(runs), DAGSTER_HOME=str(runs / "dagster_home"))
    env.pop("HMS_ROOT", None)
    (runs / "dagster_home").mkdir()
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--profile", profile, "--select", "search_episodes",
           "--no-progress", "--log-level", "ERROR"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"hms run failed in {tree}:\n{p.stderr[-3000:]}")
    return wall, target / "search"


def shard_seconds(search: Path) -> Counter:
    out: Counter = Counter()
    for f in sorted(search.glob("shard-*.stats.json")):
        stats = json.loads(f.read_text())
        out["worker"] += stats["seconds"]
        out["logs"] += stats.get("seconds/log_writing", 0.0)
        for key, v in stats.items():
            if key.startswith("seconds/") and key.count("/") == 2:
                column = key.rsplit("/", 1)[1]
                out["model columns" if column in MODEL_COLUMNS else "other columns"] += v
    return out


def episodes(search: Path) -> dict:
    out = {}
    for f in sorted(search.glob("shard-*.json")):
        if f.name.endswith((".stats.json", ".files.json")):
            continue
        for e in json.loads(f.read_text())["episodes"]:
            out[(e["house"], e["row"], e["column"])] = e["steps"]
    return out


def differ(a: list, b: list) -> bool:
    if [s[:3] for s in a] != [s[:3] for s in b]:
        return True
    return any((x[3] is None) != (y[3] is None) or (x[3] is not None and abs(x[3] - y[3]) > 1e-6)
               for x, y in zip(a, b))


def main() -> None:
    from commits import comparison_arguments, scratch_dir, this_code, worktree_of
    from references import reference_readings

    args = comparison_arguments(__doc__, profile="quick", rounds=1)
    source = Path(os.environ.get("HMS_RUNS", ROOT / "runs")) / args.profile
    if not (source / "models").is_dir() or not (source / "dataset").is_dir():
        sys.exit(f"{source}: no finished run (dataset and models); run hms run --profile {args.profile} first")

    before = reference_readings()
    work = scratch_dir(".hms_search_cost_")
    try:
        with worktree_of(args.ref, work / "old") as old_tree:
            sides = {"old": old_tree, "new": ROOT}
            results: dict[str, list] = {k: [] for k in sides}
            eps = {}
            for r in range(args.rounds):
                for k, tree in sides.items():
                    wall, search = run(tree, args.profile, source, work / k / f"round{r}")
                    results[k].append((wall, shard_seconds(search)))
                    eps[k] = episodes(search)
                    print(f"round {r} {k}: {wall:.1f} s", file=sys.stderr)
                    subprocess.run(["rm", "-rf", str(work / k / f"round{r}")])
        after = reference_readings()
        print(f"\n{args.profile}, new = {this_code()}, old = {args.ref}; "
              f"{args.rounds} round(s), the profile's workers, {os.cpu_count()} cores\n")
        print("| | old s | new s | new / old |\n| --- | ---: | ---: | ---: |")

        def mean(xs):
            return sum(xs) / len(xs)

        for part, what in (("worker", "search workers, all shards"), ("model columns", "pairs whose object policy is a model"),
                           ("other columns", "the other pairs"), ("logs", "writing the episode logs")):
            o = mean([s[part] for _, s in results["old"]])
            n = mean([s[part] for _, s in results["new"]])
            print(f"| {what} | {o:.1f} | {n:.1f} | {n / o if o else float('nan'):.2f} |")
        o, n = mean([w for w, _ in results["old"]]), mean([w for w, _ in results["new"]])
        print(f"| the stage (wall of `hms run --select search_episodes`) | {o:.1f} | {n:.1f} | {n / o:.2f} |")
        changed = [k for k in eps["old"] if k not in eps["new"] or differ(eps["old"][k], eps["new"][k])]
        acts = [k for k in changed if k in eps["new"] and [s[:3] for s in eps["old"][k]] != [s[:3] for s in eps["new"][k]]]
        print(f"\n{len(eps['old'])} episodes: {len(changed)} differ (a score by more than 1e-6 or an action), "
              f"{len(acts)} of them in their actions{': ' + ', '.join(' '.join(k) for k in acts[:5]) if acts else ''}")
        print(f"\nreferences before: {json.dumps(before)}; after: {json.dumps(after)}")
    finally:
        subprocess.run(["rm", "-rf", str(work)])


if __name__ == "__main__":
    main()
