"""The benchmarks' reference workloads, read once: how fast this machine is right now.

    python benchmarks/references.py [--label before]

Prints one JSON line: the training benchmark's reference (a fixed 4-layer CNN forward and
backward on 100 crops of 64 px, two torch threads as that benchmark reads it, best of 6, ms) and the search benchmark's (a
fixed numpy composite of 8 depth layers, best of 30, ms). Read before and after a long
measurement (a whole ``hms run``), they tell a slow day or a busy machine from slow code: on
2026-12-15, the day of the fast paper run, they read 55-60 ms and ~4.0 ms.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def reference_readings() -> dict:
    """{"time", "training_reference_ms", "search_reference_ms"}: the two references read now
    (torch's thread count put back after)."""
    import torch

    import search
    import training

    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # as benchmarks/training.py reads its reference
    try:
        return {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "training_reference_ms": round(training.reference(), 1),
                "search_reference_ms": round(search.reference(), 2)}
    finally:
        torch.set_num_threads(threads)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--label", default="", help="a word to tell the readings apart (before, after)")
    args = ap.parse_args()
    print(json.dumps({"label": args.label, **reference_readings()}), flush=True)


if __name__ == "__main__":
    main()
