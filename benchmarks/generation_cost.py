"""What generating a profile's dataset costs with this code against an earlier commit's, back to back.

    python benchmarks/generation_cost.py --ref a0e609a [--profile paper] [--train 200 --test 100]
        [--rounds 1] [--library runs/paper/objects]

Both trees run ``hms run`` on the same profile, cut to the first ``--train``/``--test`` houses
(houses are independent of each other, so the first N houses of ``paper`` are exactly the first
N houses of the full run: the per-house cost is an unbiased sample of the whole). The reference
tree is a ``git worktree`` of ``--ref`` under /tmp, the new one a copy of the working tree (with
uncommitted changes); each runs with its own code and assets (``PYTHONPATH``), outputs in
temporary ``HMS_RUNS`` directories and its own Dagster instance (never the repository's). The
object import is not timed: each side gets its library built once before the timed rounds (the
catalogue's descriptions differ between versions, so each builds its own; the import's work is
the same; ``--library`` copies an existing library of this code's catalogue, e.g. ``runs/paper/objects``,
for the new side instead of building it). Rounds alternate old, new, old, new... so that the
machine's drift affects both. A timed run that had to import objects after all (its library not
current) is flagged in the output.

Prints a Markdown table: per stage the seconds of each side (the stages' own ``seconds``
metadata), the wall time of the whole ``hms run`` and the ratio new / old.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("storage_layouts", "object_placements", "renders", "dataset_split")


def sample_profile(tree: Path, profile: str, n_train: int, n_test: int, out_dir: Path) -> Path:
    data = yaml.safe_load((tree / "assets" / "profiles" / f"{profile}.yaml").read_text())
    name = f"{profile}_sample"
    data["name"] = name
    data["generation"]["train_graphs"], data["generation"]["test_graphs"] = n_train, n_test
    path = out_dir / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def run(tree: Path, profile_path: Path, runs: Path, select: str | None = None) -> tuple[float, dict]:
    env = dict(os.environ, PYTHONPATH=str(tree), HMS_RUNS=str(runs), DAGSTER_HOME=str(runs / "dagster_home"))
    env.pop("HMS_ROOT", None)
    (runs / "dagster_home").mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--profile", str(profile_path), "--no-progress",
           "--log-level", "ERROR"] + (["--select", select] if select else [])
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1) or "materialised" not in p.stderr:  # 1: a check failed; still timed
        sys.exit(f"hms run failed in {tree}:\n{p.stderr[-3000:]}")
    seconds = {}
    for line in p.stderr.splitlines():
        m = re.match(r"materialised (\w+): .*?seconds=([0-9.]+)", line)
        if m:
            seconds[m.group(1)] = float(m.group(2))
    failed = [ln for ln in p.stderr.splitlines() if ln.startswith("check ") and "FAILED" in ln]
    imported = re.search(r"materialised object_library: .*?shards_run=([0-9]+)", p.stderr)
    return wall, {"seconds": seconds, "failed_checks": failed,
                  "library_shards_run": int(imported.group(1)) if imported else 0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref", required=True, help="the earlier commit to compare with")
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--train", type=int, default=200)
    ap.add_argument("--test", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--library", type=Path, default=None,
                    help="an object library of this code's catalogue to copy for the new side (not rebuilt)")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="hms_cost_"))
    old_tree = work / "old"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old_tree), args.ref], check=True,
                   capture_output=True)
    try:
        # the working tree as it is, copied: each side runs from its own tree, with its own
        # dagster.yaml and so its own Dagster instance (never the repository's runs/dagster)
        new_tree = work / "new_tree"
        for part in ("hms", "pipeline", "assets"):
            shutil.copytree(ROOT / part, new_tree / part, ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copy(ROOT / "dagster.yaml", new_tree / "dagster.yaml")
        sides = {"old": old_tree, "new": new_tree}
        profiles = {k: sample_profile(t, args.profile, args.train, args.test, work / k) for k, t in sides.items()
                    if (work / k).mkdir(parents=True, exist_ok=True) or True}
        libs = {}
        for k, t in sides.items():  # build each side's object library once, untimed
            runs = work / k / "lib"
            if k == "new" and args.library is not None:
                shutil.copytree(args.library, runs / f"{args.profile}_sample" / "objects")
            run(t, profiles[k], runs, select="object_library")
            libs[k] = runs / f"{args.profile}_sample" / "objects"
        results = {k: [] for k in sides}
        for r in range(args.rounds):
            for k, t in sides.items():
                runs = work / k / f"round{r}"
                shutil.copytree(libs[k], runs / f"{args.profile}_sample" / "objects")
                wall, info = run(t, profiles[k], runs, select="*dataset_split")  # generation, with its checks
                results[k].append((wall, info))
                print(f"round {r} {k}: {wall:.1f} s {info}", file=sys.stderr)
                shutil.rmtree(runs, ignore_errors=True)
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True).stdout.strip())
        print(f"\n{args.profile}, first {args.train} train / {args.test} test houses; new = {rev}"
              f"{' + uncommitted changes' if dirty else ''}, old = {args.ref}; {args.rounds} round(s), "
              f"{os.cpu_count()} cores\n")
        print("| stage | old s | new s | new / old |\n| --- | ---: | ---: | ---: |")

        def mean(xs):
            return sum(xs) / len(xs) if xs else float("nan")

        for st in STAGES:
            o = mean([i["seconds"].get(st, 0.0) for _, i in results["old"]])
            n = mean([i["seconds"].get(st, 0.0) for _, i in results["new"]])
            print(f"| {st} | {o:.1f} | {n:.1f} | {n / o if o else float('nan'):.2f} |")
        o, n = mean([w for w, _ in results["old"]]), mean([w for w, _ in results["new"]])
        print(f"| whole `hms run` (wall, library reused) | {o:.1f} | {n:.1f} | {n / o:.2f} |")
        for k in sides:
            for _, i in results[k]:
                if i["failed_checks"]:
                    print(f"\n{k}: {'; '.join(i['failed_checks'])}")
                if i["library_shards_run"]:
                    print(f"\n{k}: the timed run imported {i['library_shards_run']} object shard(s): its time includes them")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old_tree)], capture_output=True)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
