"""What the generation's asset checks leave in the process that runs them.

    python benchmarks/check_memory.py --profile P [--here]

On a profile whose generation is done (``hms run --select '*dataset_split'`` first), runs the
five checks of the library and the houses (library_complete, layouts_valid, placements_verified,
visibility_consistent, split_rules) one after the other as Dagster invokes them, in this one
process, and after each (garbage collected, heap trimmed: what ``hms run`` does after every
step) prints this process's private memory (USS) and pymalloc's account of itself
(``sys._debugmallocstats``: the arenas it holds, the bytes of the objects in them). ``--here``
runs every check in this process whatever the profile's size; without it, those that read the
houses run apart from ``pipeline.checks.WORKER_MIN_HOUSES`` houses, as in ``hms run``. The last
line is a digest of the checks' results, the same either way.

Why: ``hms run``'s process lives through every stage, and pymalloc gives an arena back only
when every object in it is freed: what a check read and let go can stay (docs/BENCHMARKS.md,
"what hms run's own process keeps").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
import tempfile
import time


def pymalloc_stats() -> dict[str, int]:
    """The arenas pymalloc holds and the bytes of the objects in them, from ``sys._debugmallocstats``
    (which writes to the C stderr: read back through a file)."""
    with tempfile.TemporaryFile() as f:
        saved = os.dup(2)
        sys.stderr.flush()
        os.dup2(f.fileno(), 2)
        try:
            sys._debugmallocstats()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        f.seek(0)
        text = f.read().decode()

    def count(key: str) -> int:
        return int(re.search(rf"{re.escape(key)}\s*=\s*([\d,]+)", text)[1].replace(",", ""))

    arena_bytes = int(re.search(r"arenas \* \d+ bytes/arena\s*=\s*([\d,]+)", text)[1].replace(",", ""))
    return {"arenas": count("# arenas allocated current"), "arena_bytes": arena_bytes,
            "object_bytes": count("# bytes in allocated blocks")}


def reading(label: str, seconds: float | None = None) -> dict:
    import psutil

    from hms.core.memory import release_memory

    release_memory()
    row = {"after": label, "uss_mib": round(psutil.Process().memory_full_info().uss / 2**20, 1)}
    stats = pymalloc_stats()
    row.update(arenas_mib=round(stats["arena_bytes"] / 2**20, 1), objects_mib=round(stats["object_bytes"] / 2**20, 1))
    if seconds is not None:
        row["seconds"] = round(seconds, 1)
    print(json.dumps(row), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", required=True, help="a profile name or YAML path whose generation is done")
    ap.add_argument("--here", action="store_true", help="every check in this process")
    args = ap.parse_args()
    import pipeline.checks as checks
    from pipeline.resources import HMSProfile

    if args.here:
        checks.WORKER_MIN_HOUSES = 10**9
    hms = HMSProfile(profile=args.profile)
    reading("imports")
    results = []
    for check in (checks.library_complete, checks.layouts_valid, checks.placements_verified,
                  checks.visibility_consistent, checks.split_rules):
        t0 = time.perf_counter()
        r = check(hms=hms)
        results.append([check.check_key.name, r.passed, r.metadata["problems"].value, r.metadata["summary"].value])
        reading(check.check_key.name, time.perf_counter() - t0)
    digest = hashlib.sha256(json.dumps(results, sort_keys=True, default=str).encode()).hexdigest()
    print(json.dumps({"passed": [r[1] for r in results], "results_sha256": digest[:16]}), flush=True)


if __name__ == "__main__":
    main()
