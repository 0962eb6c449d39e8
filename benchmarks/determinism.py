"""Two generation runs of one profile with different worker counts and shard sizes: the same files?

    python benchmarks/determinism.py --profile quick [--a 5,2] [--b 3,1] [--select "*dataset_split"] [--keep DIR]

Each side is ``hms run --profile <copy> --select "*dataset_split"`` (object import, layouts,
physics, renders, dataset: the generation half) from nothing, in its own temporary ``HMS_RUNS``
and Dagster instance, never the repository's ``runs/``. ``--a``/``--b`` are
``graphs_per_shard,workers`` of each side (workers 1 runs the shards in the ``hms run``
process itself, 2 in a pool of two spawned processes). The profile copy keeps the profile's
name (it is written into files, e.g. ``dataset/index.json``); only those two keys change.

The comparison is ``hms.contents.sharding_free_contents``: every file by sha256, shard files by
their houses. Prints the shard counts, the number of entries compared, the wall time of each
side and every difference; exit 1 if there is any.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def side(spec: str) -> tuple[int, int]:
    try:
        gps, workers = (int(x) for x in spec.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{spec!r}: expected graphs_per_shard,workers, e.g. 5,2") from None
    return gps, workers


def run_side(profile: str, gps: int, workers: int, where: Path, select: str) -> tuple[Path, float]:
    from hms.core.config import profiles_dir

    data = yaml.safe_load((profiles_dir() / f"{profile}.yaml").read_text())
    data["generation"]["graphs_per_shard"] = gps
    data["workers"] = workers
    (where / "profile").mkdir(parents=True)
    path = where / "profile" / f"{profile}.yaml"  # the name must be the file's
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    home = where / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    env = {**os.environ, "HMS_RUNS": str(where / "runs"), "HMS_DAGSTER_HOME": str(home), "DAGSTER_HOME": str(home)}
    t0 = time.time()
    hms = Path(sys.executable).with_name("hms")
    r = subprocess.run([str(hms), "run", "--profile", str(path), "--select", select, "--no-progress",
                        "--log-level", "WARNING"], cwd=ROOT, env=env)
    if r.returncode:
        sys.exit(f"hms run ({gps} houses a shard, {workers} workers) failed with exit {r.returncode}")
    return where / "runs" / profile, time.time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--a", type=side, default=(5, 2), help="graphs_per_shard,workers of the first run (default 5,2)")
    ap.add_argument("--b", type=side, default=(3, 1), help="graphs_per_shard,workers of the second run (default 3,1)")
    ap.add_argument("--select", default="*dataset_split",
                    help="what each side materialises (default: the generation half, *dataset_split)")
    ap.add_argument("--keep", type=Path, default=None, help="keep both runs in this folder (default: removed)")
    args = ap.parse_args()

    from hms.contents import differences, sharding_free_contents
    from hms.houses.plan import STAGE_SHARDS
    from hms.profiles import load_profile

    base = Path(tempfile.mkdtemp(prefix="hms-determinism-")) if args.keep is None else args.keep
    try:
        results = []
        for label, (gps, workers) in (("a", args.a), ("b", args.b)):
            root, seconds = run_side(args.profile, gps, workers, base / label, args.select)
            os.environ["HMS_RUNS"] = str(root.parent)
            profile = load_profile(base / label / "profile" / f"{args.profile}.yaml")
            shards = {}
            for s in STAGE_SHARDS:
                try:
                    shards[s] = len(STAGE_SHARDS[s](profile))
                except FileNotFoundError:  # a stage the selection left out
                    pass
            results.append((gps, workers, seconds, shards, sharding_free_contents(root)))
        (ga, wa, sa, sha, a), (gb, wb, sb, shb, b) = results
        diff = differences(a, b)
        files = sum(1 for k in a if "/house:" not in k and "/row:" not in k)
        print(f"\n{args.profile}: run a = {ga} houses a shard, {wa} worker(s), {sa / 60:.1f} min, shards {sha}")
        print(f"{args.profile}: run b = {gb} houses a shard, {wb} worker(s), {sb / 60:.1f} min, shards {shb}")
        print(f"compared {len(a)} entries ({files} files byte for byte, {len(a) - files} houses/rows of shard files; "
              f"{sum(k.endswith('.npz') for k in a)} .npz): {len(diff)} difference(s)")
        for k in diff[:50]:
            print(f"  differs: {k}")
        sys.exit(1 if diff else 0)
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
