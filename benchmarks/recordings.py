"""Writing the episodes' Rerun recordings: this code's ``write_rrd`` against an earlier commit's,
on the same timelines, and what a viewer shows at every step of both.

    python benchmarks/recordings.py --ref 0189143 [--profile ci] [--episodes 108]

The timelines are a finished run's (``runs/<profile>``, or ``$HMS_RUNS``): the search of its first
test shard is run again in a hard-linked copy under ``runs/`` (the run itself is not written to),
with the recordings kept in memory instead of written. Then each side writes all of them, in
this process, one after the other (the earlier commit's ``hms/episodes/rerun_log.py`` read from
git), and every recording of the two is read back: at each step, each entity's latest value of
each component, unless a Clear of the entity came later (what Rerun's viewer shows there).
Prints the milliseconds per recording of each side, their ratio, how many recordings show
something else at some step (and the first such step), and the reference workloads before and
after (``benchmarks/references.py``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(Path(__file__).resolve().parent)]  # this tree's hms, whatever the venv installed


def writer_of(ref: str | None, work: Path):
    """``hms/episodes/rerun_log.py`` of ``ref`` (None: this tree's) as a module of its own."""
    if ref is None:
        from hms.episodes import rerun_log

        return rerun_log
    p = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:hms/episodes/rerun_log.py"], capture_output=True,
                       text=True)
    if p.returncode != 0:
        print(f"--ref {ref}: {(p.stderr.strip().splitlines() or ['git show failed'])[-1]}", file=sys.stderr)
        raise SystemExit(2)
    path = work / f"rerun_log_{''.join(c if c.isalnum() else '_' for c in ref)}.py"
    path.write_text(p.stdout)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def timelines(profile_name: str, runs: Path, work: Path) -> list:
    """The timelines of the first test shard's episodes, searched again in a linked copy of the run."""
    copy = work / "runs"
    copy.mkdir()
    # hard links where the run and runs/ share a file system, else copies: the run is never written
    shutil.copytree(runs / profile_name, copy / profile_name, copy_function=_link_or_copy)
    os.environ["HMS_RUNS"] = str(copy)
    import hms.episodes.rerun_log as rerun_log
    import hms.search.evaluate as evaluate
    from hms.profiles import load_profile

    kept: list = []
    rerun_log.write_rrds_apart = lambda items: kept.extend(tl for tl, _ in items)
    evaluate._search_worker(evaluate.search_shards(load_profile(profile_name))[0])
    return kept


def _same(a, b) -> bool:
    if a == b:
        return True
    try:  # box corners and sizes computed in another order: the same pixels
        x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        return False
    return x.shape == y.shape and bool(np.allclose(x, y, atol=1e-3))  # no broadcasting: as many instances


def first_difference(a: dict[int, dict], b: dict[int, dict]) -> tuple | None:
    for step in sorted(set(a) | set(b)):
        x, y = a.get(step, {}), b.get(step, {})
        for key in sorted(set(x) | set(y)):
            if key not in x or key not in y or not _same(x[key], y[key]):
                return step, key
    return None


def main() -> None:
    from commits import scratch_dir, this_code
    from references import reference_readings

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref", required=True, help="the earlier commit whose write_rrd to compare with")
    ap.add_argument("--profile", default="ci")
    ap.add_argument("--episodes", type=int, default=108, help="at most this many of the shard's recordings")
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error(f"--episodes {args.episodes}: give 1 or more")
    runs = Path(os.environ.get("HMS_RUNS", ROOT / "runs"))
    if not (runs / args.profile / "search" / "episodes.parquet").exists():
        print(f"{runs / args.profile}: no finished run of {args.profile} there (run `hms run --profile "
              f"{args.profile}` first, or set HMS_RUNS)", file=sys.stderr)
        raise SystemExit(2)
    before = reference_readings()
    work = scratch_dir(".hms_recordings_")
    try:
        items = timelines(args.profile, runs, work)[: args.episodes]
        if not items:
            print(f"{runs / args.profile}: its first test shard logs no episode (search.log_pairs); "
                  f"nothing to write", file=sys.stderr)
            raise SystemExit(2)
        sides = {"old": writer_of(args.ref, work), "new": writer_of(None, work)}
        ms: dict[str, float] = {}
        for side, module in sides.items():
            module.write_rrd(items[0], work / f"warm_{side}.rrd")  # Rerun's first use, apart
            t0 = time.perf_counter()
            for k, tl in enumerate(items):
                module.write_rrd(tl, work / f"{side}_{k}.rrd")
            ms[side] = 1000 * (time.perf_counter() - t0) / len(items)
        from hms.episodes.rerun_log import shown_at_each_step as shown

        differ = [(k, d) for k in range(len(items))
                  if (d := first_difference(shown(work / f"old_{k}.rrd"), shown(work / f"new_{k}.rrd")))]
        after = reference_readings()
        steps = sum(len(tl.steps) for tl in items)
        print(f"\n{len(items)} recordings of {args.profile} ({steps} steps), new = {this_code()}, old = {args.ref}\n")
        print(f"| side | ms per recording |\n| --- | ---: |\n| old | {ms['old']:.1f} |\n| new | {ms['new']:.1f} |")
        print(f"\nnew / old {ms['new'] / ms['old']:.2f}; recordings showing something else at some step: "
              f"{len(differ)}" + (f" (first: recording {differ[0][0]}, step and component {differ[0][1]})" if differ else ""))
        print(f"\nreferences before: {json.dumps(before)}; after: {json.dumps(after)}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
