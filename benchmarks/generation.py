"""Benchmarks of the generation stages, each against its slow reference in the same process.

    python benchmarks/generation.py [--only settle|render|layers] [--shelves 30] [--profile ci]

Settling: settled 15-object shelves per second.
Both methods get the same shelves (same models, stable poses and footprints), in the same
process, interleaved shelf by shelf so that machine load affects both alike:

- ours: put every object at rest height on its free footprint, settle the whole shelf, verify
  (on shelf, penetration <= 1 mm, at rest, no drift), resample failures;
- reference: drop the objects one at a time from 10 cm above the board and wait until each is
  at rest before the next (then verify the same way, without the drift test).

Rendering: observed shelves per second, where observing a shelf means what a search episode
needs: detections (visibility of every object, boxes) and crops of the detected objects at the
start and after each removal, removing the front-most detected object each time until the shelf
is empty. Same settled 15-object shelves for both:

- ours: render every object alone and the empty shelf once, then composite each state from the
  depth layers (visibility, detections and crops from the composite); as the pipeline runs it
  (models kept loaded between shelves, empty bays rendered once per distinct bay) and with each
  object loaded into a fresh world instead;
- reference: render every object alone once (for the pixel counts visibility needs), then
  re-render the scene with TinyRenderer after each removal.

Layers (``--only layers``, not in the default run): the profile's own placed shelves rendered
as layers in steady state (after a warm-up pass over the same shelves, as deep into a long run
every model has been seen), models kept loaded vs each object loaded into a fresh world.

Prints Markdown tables for docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from datetime import date

import numpy as np

from hms.core.paths import assets_dir
from hms.objects.stage import build_library
from hms.physics.proposal import Placement, propose
from hms.physics.world import ShelfWorld, drop_one_at_a_time, settle
from hms.profiles import load_profile
from hms.world.containers import load_container_models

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


def machine() -> str:
    return (f"{date.today()}, {platform.node()} ({os.cpu_count()} cores, {platform.processor() or platform.machine()}), "
            f"python {platform.python_version()}")


def bench_settle(args, profile, library, geom) -> None:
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
    print(f"# settling benchmark, {machine()}, profile {profile.name}, {n} shelves x 15 objects, 1 process\n")
    print("| method | shelves/s | ms/shelf | sim steps/shelf | objects verified | dropped/failed |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    print(f"| rest-height placement + settle (ours) | {n / t_ours:.1f} | {1000 * t_ours / n:.1f} | {steps_ours / n:.0f} | "
          f"{verified_ours}/{15 * n} | {dropped_ours} |")
    print(f"| drop one at a time from 10 cm (reference) | {n / t_ref:.2f} | {1000 * t_ref / n:.1f} | {steps_ref / n:.0f} | "
          f"{15 * n - failed_ref}/{15 * n} | {failed_ref} |")
    print(f"\nspeed-up: {t_ref / t_ours:.1f}x; worst penetration after settling (ours): {1000 * max(pen):.2f} mm")


def bench_render(args, profile, library, geom) -> None:
    from hms.vision.observe import ShelfView, square_crop
    from hms.vision.render import ShelfRenderer, shelf_camera

    r = profile.render
    det = profile.detector
    cam = shelf_camera(geom, r.width, r.height, r.fov)
    world, renderer = ShelfWorld(), ShelfRenderer()
    # ours as the pipeline runs it (models kept loaded between shelves), and without that cache
    ours = {"cached": ShelfRenderer(cached_models=r.cached_models), "fresh": ShelfRenderer(cached_models=0)}
    rng = np.random.default_rng(args.seed + 1)
    t = {"cached": 0.0, "fresh": 0.0}
    t_ref = 0.0
    states = crops_ours = crops_ref = 0
    mismatches = 0
    for _ in range(args.shelves):
        settled, _ = settle(world, make_shelf(rng, library, geom, profile), geom, library, profile.physics, lambda pl, t: None)
        objs = [(pl.key, pl.model.id, pl.scale, tuple(pl.final_position), tuple(pl.final_orientation)) for pl in settled]

        # ours: layers once, then composites
        seqs = {}
        for name, rend in ours.items():
            t0 = time.perf_counter()
            layers = rend.render_layers(geom, None, objs, library, cam)
            view = ShelfView(layers, det.min_visible, det.occluder_min_fraction)
            removed: set[str] = set()
            seq_ours = seqs[name] = []
            while len(removed) < len(objs):
                rgb, depth, _ = layers.composite([o[0] for o in objs if o[0] not in removed])
                detected = view.detected(frozenset(removed))
                for oid in detected:
                    square_crop(rgb, view.visible_bbox(oid, frozenset(removed)), r.crop_size, r.crop_scale)
                    crops_ours += name == "cached"
                states += name == "cached"
                if not detected:
                    break
                front = min(detected, key=lambda i: float(layers.objects[i].depth.min()))
                seq_ours.append(front)
                removed.add(front)
            t[name] += time.perf_counter() - t0

        # reference: alone renders for pixel counts, then a real render per state
        t0 = time.perf_counter()
        alone = {oid: ShelfRenderer.count_alone(renderer, geom, library, cam, o) for oid, o in ((o[0], o) for o in objs)}
        removed = set()
        seq_ref = []
        while len(removed) < len(objs):
            present = [o for o in objs if o[0] not in removed]
            rgb, _, index = renderer.render_scene(geom, None, present, library, cam)
            counts = np.bincount(index[index >= 0].ravel(), minlength=len(present))
            detected = [o[0] for k, o in enumerate(present) if alone[o[0]] and counts[k] / alone[o[0]] >= det.min_visible]
            for oid in detected:
                k = [o[0] for o in present].index(oid)
                ys, xs = np.nonzero(index == k)
                H, W = index.shape
                bb = ((xs.min() + xs.max() + 1) / 2 / W, (ys.min() + ys.max() + 1) / 2 / H,
                      (xs.max() + 1 - xs.min()) / W, (ys.max() + 1 - ys.min()) / H)
                square_crop(rgb, bb, r.crop_size, r.crop_scale)
                crops_ref += 1
            if not detected:
                break
            front = min(detected, key=lambda i: float(layers.objects[i].depth.min()))
            seq_ref.append(front)
            removed.add(front)
        t_ref += time.perf_counter() - t0
        mismatches += any(seq != seq_ref for seq in seqs.values())
    world.close()
    renderer.close()
    for rend in ours.values():
        rend.close()
    t_ours = t["cached"]
    n = args.shelves
    print(f"# rendering benchmark, {machine()}, profile {profile.name}, {n} settled shelves x 15 objects, "
          f"{r.width}x{r.height}, {states / n:.1f} states per shelf, 1 process\n")
    print("| method | shelves/s | ms/shelf | ms/state | crops |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print(f"| depth layers + composites (ours) | {n / t_ours:.2f} | {1000 * t_ours / n:.1f} | {1000 * t_ours / states:.2f} | {crops_ours} |")
    tf = t["fresh"]
    print(f"| ours, each object loaded into a fresh world (`cached_models: 0`) | {n / tf:.2f} | {1000 * tf / n:.1f} | {1000 * tf / states:.2f} | {crops_ours} |")
    print(f"| re-render after each removal (reference) | {n / t_ref:.2f} | {1000 * t_ref / n:.1f} | {1000 * t_ref / states:.2f} | {crops_ref} |")
    print(f"\nspeed-up: {t_ref / t_ours:.2f}x over the reference, {tf / t_ours:.2f}x from keeping models loaded; "
          f"removal sequences that differ between ours and the reference: {mismatches}/{n}")


def bench_layers(args, profile, library) -> None:
    """Layers of the profile's own placed shelves, in steady state (every model seen before, as in
    a long run): models kept loaded vs each object loaded into a fresh world."""
    from hms.houses.plan import load_houses
    from hms.vision.layers import render_shelf
    from hms.vision.render import ShelfRenderer

    houses = load_houses(profile, "placements", "train")  # materialise object_placements first
    shelves = [(c, s) for h in houses for c, s in h.shelves()][: args.shelves]
    ways = {"cached": ShelfRenderer(cached_models=profile.render.cached_models), "fresh": ShelfRenderer(cached_models=0)}
    for r in ways.values():  # warm up: pybullet's OBJ parse cache, the model stage, the bay cache
        for c, s in shelves:
            render_shelf(r, profile, c, s, library)
    t = dict.fromkeys(ways, 0.0)
    for c, s in shelves:
        for name, r in ways.items():
            t0 = time.perf_counter()
            render_shelf(r, profile, c, s, library)
            t[name] += time.perf_counter() - t0
    for r in ways.values():
        r.close()
    n = len(shelves)
    objects = sum(len(s.objects) for _, s in shelves)
    print(f"# layers benchmark, {machine()}, profile {profile.name}, {n} placed shelves ({objects / n:.1f} objects "
          f"each), warm, 1 process\n")
    print("| method | ms/shelf |")
    print("| --- | ---: |")
    print(f"| models kept loaded (`cached_models: {profile.render.cached_models}`) | {1000 * t['cached'] / n:.1f} |")
    print(f"| each object loaded into a fresh world (`cached_models: 0`) | {1000 * t['fresh'] / n:.1f} |")
    print(f"\nspeed-up from keeping models loaded: {t['fresh'] / t['cached']:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shelves", type=int, default=30)
    ap.add_argument("--profile", default="ci", help="profile whose object library is used (built if missing)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=["settle", "render", "layers"], default=None,
                    help="layers: the profile's placed shelves (materialise object_placements first)")
    args = ap.parse_args()

    profile = load_profile(args.profile)
    library = build_library(profile)
    geom = load_container_models(assets_dir() / profile.generation.containers)["pantry"][1].shelf("middle_shelf")
    if args.only in (None, "settle"):
        bench_settle(args, profile, library, geom)
        print()
    if args.only in (None, "render"):
        bench_render(args, profile, library, geom)
    if args.only == "layers":
        bench_layers(args, profile, library)


if __name__ == "__main__":
    main()
