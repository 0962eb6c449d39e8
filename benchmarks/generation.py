"""Benchmark: settled 15-object shelves per second, our method against the slow reference.

    python benchmarks/generation.py [--shelves 30] [--profile ci]

Both methods get the same shelves (same models, stable poses and footprints), in the same
process, interleaved shelf by shelf so that machine load affects both alike:

- ours: put every object at rest height on its free footprint, settle the whole shelf, verify
  (on shelf, penetration <= 1 mm, at rest, no drift), resample failures;
- reference: drop the objects one at a time from 10 cm above the board and wait until each is
  at rest before the next (then verify the same way, without the drift test).

Prints a Markdown table for docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from datetime import date

import numpy as np

from hms.config import load_profile
from hms.containers import load_container_models
from hms.objects.build import build_library
from hms.paths import assets_dir
from hms.physics import Placement, ShelfWorld, drop_one_at_a_time, propose, settle

CATEGORIES = ("canned_food", "drinks", "dairy", "snacks", "cups", "medicine", "cooking", "coffee", "fruit")


def make_shelf(rng, library, geom, profile, n=15):
    models = [m for c in CATEGORIES for m in library.by_category().get(c, [])]
    order = rng.permutation(len(models))
    taken, out = [], []
    for i in order:
        if len(out) == n:
            break
        m = models[i]
        got = propose(rng, library, m, 1.0, "whole", geom, taken, profile.physics, profile.generation)
        if got is None:
            continue
        R, pos, slot, h = got
        taken.append(slot)
        out.append(Placement(f"o{len(out)}", m, 1.0, "whole", R, pos, slot, h))
    if len(out) < n:
        raise RuntimeError(f"could not place {n} objects on the benchmark shelf")
    return out


def copy(pls):
    return [Placement(p.key, p.model, p.scale, p.side, p.rotation.copy(), p.position.copy(), p.slot, p.height) for p in pls]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shelves", type=int, default=30)
    ap.add_argument("--profile", default="ci", help="profile whose object library is used (built if missing)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    profile = load_profile(args.profile)
    library = build_library(profile)
    geom = load_container_models(assets_dir() / profile.generation.containers)["pantry"][1].shelf("middle_shelf")
    world = ShelfWorld()
    rng = np.random.default_rng(args.seed)
    t_ours = t_ref = 0.0
    verified_ours = dropped_ours = failed_ref = steps_ours = steps_ref = 0
    pen = []
    for _ in range(args.shelves):
        shelf = make_shelf(rng, library, geom, profile)
        t0 = time.perf_counter()
        settled, report = settle(world, copy(shelf), geom, library, profile.physics, lambda pl, taken: None)
        t_ours += time.perf_counter() - t0
        verified_ours += len(settled)
        dropped_ours += len(report.dropped)
        steps_ours += report.steps
        pen.append(report.max_penetration)
        t0 = time.perf_counter()
        steps, failed = drop_one_at_a_time(world, copy(shelf), geom, library, profile.physics)
        t_ref += time.perf_counter() - t0
        failed_ref += failed
        steps_ref += steps
    world.close()
    n = args.shelves
    print(f"# settling benchmark, {date.today()}, {platform.node()} ({os.cpu_count()} cores, {platform.processor() or platform.machine()}), "
          f"python {platform.python_version()}, profile {profile.name}, {n} shelves x 15 objects, 1 process\n")
    print("| method | shelves/s | ms/shelf | sim steps/shelf | objects verified | dropped/failed |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    print(f"| rest-height placement + settle (ours) | {n / t_ours:.1f} | {1000 * t_ours / n:.1f} | {steps_ours / n:.0f} | "
          f"{verified_ours}/{15 * n} | {dropped_ours} |")
    print(f"| drop one at a time from 10 cm (reference) | {n / t_ref:.2f} | {1000 * t_ref / n:.1f} | {steps_ref / n:.0f} | "
          f"{15 * n - failed_ref}/{15 * n} | {failed_ref} |")
    print(f"\nspeed-up: {t_ref / t_ours:.1f}x; worst penetration after settling (ours): {1000 * max(pen):.2f} mm")


if __name__ == "__main__":
    main()
