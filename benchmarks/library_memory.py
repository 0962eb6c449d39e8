"""The object library's shards one after the other in one process, as a pool's worker runs them.

    python benchmarks/library_memory.py [--profile paper] [--half 0|1] [--untrimmed]

Imports the real-mesh catalogue's categories (the shards of ``object_library``) in this one
process through ``hms.core.shards._run_one``, every other category from ``--half`` (one of two
workers' share), into ``runs/<profile>/objects/`` (set ``HMS_RUNS`` to a scratch folder: a
finished library there is overwritten shard by shard). A thread samples the resident set every
50 ms; after each shard it prints the category, the resident set between shards and the peak so
far (MiB), then one JSON line.

``--untrimmed``: the control, without the collection and heap trim ``_run_one`` makes after each
shard (``hms.core.shards.release_memory`` replaced by a no-op).
"""

from __future__ import annotations

import argparse
import json
import threading
import time


def rss_mib() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) // 1024 for line in f if line.startswith("VmRSS:"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="paper", help="a profile with objects.source: catalogue (default paper)")
    ap.add_argument("--half", type=int, choices=(0, 1), default=0, help="every other category from this one")
    ap.add_argument("--untrimmed", action="store_true", help="the control: no trim after each shard")
    ap.add_argument("--limit", type=int, help="the first N categories of the half only (a quick look)")
    args = ap.parse_args()
    peak = [0]

    def sample() -> None:
        while True:
            peak[0] = max(peak[0], rss_mib())
            time.sleep(0.05)

    threading.Thread(target=sample, daemon=True).start()
    import hms.core.shards as shards
    from hms.core.paths import assets_dir
    from hms.objects.catalogue import CATALOGUE, SOURCES, load_catalogue
    from hms.objects.stage import _catalogue_worker
    from hms.profiles import load_profile

    profile = load_profile(args.profile)
    if profile.objects.source != "catalogue":
        raise SystemExit(f"--profile: {profile.name}'s objects.source is {profile.objects.source!r}, not catalogue")
    if args.untrimmed:
        shards.release_memory = lambda: True
    root = profile.paths.objects
    inputs = (assets_dir() / CATALOGUE, assets_dir() / SOURCES, assets_dir() / "categories.yaml")
    todo = [shards.Shard("objects", cat, 0, root / "catalogue" / f"{cat}.json", inputs,
                         profile.digest("objects", "seed"), profile.source)
            for cat in sorted({e.category for e in load_catalogue()})][args.half::2][: args.limit]
    (root / "catalogue").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for shard in todo:
        shards._run_one(_catalogue_worker, shard)
        time.sleep(0.1)  # a sample after the shard's end
        print(f"{shard.split}: between shards {rss_mib()} MiB, peak so far {peak[0]} MiB", flush=True)
    print(json.dumps({"profile": profile.name, "half": args.half, "untrimmed": args.untrimmed, "peak_mib": peak[0],
                      "end_mib": rss_mib(), "seconds": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
