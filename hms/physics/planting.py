"""Make sure every test house can be searched: it must hide at least one held-out object that a
removal sequence can uncover (held-out models occur at most once in a test house: hms.layout).

Chance usually does it (about a quarter of all objects start hidden). When it does not, one
shelf holding a held-out object is placed again with that object at the back and the shelf's
largest object right in front of it, settled, rendered and checked; up to
``split.plant_attempts`` tries over the shelves with held-out objects.
"""

from __future__ import annotations

from collections import Counter

from hms.core.config import Profile
from hms.layout.sampling import house_rng
from hms.objects.library import ObjectLibrary
from hms.physics.placement import ModelPool, place_shelf, prune_house
from hms.physics.world import ShelfWorld
from hms.world.scene_graph import House


def hidden_held_out(house: House, library: ObjectLibrary, profile: Profile, renderer, held: set[str], shelves=None) -> list[str]:
    """Ids of held-out objects that start below the detector's threshold and can be found (a
    feasible removal sequence exists): the test target is drawn among them."""
    from hms.vision.layers import render_shelf, shelf_view

    out = []
    for c, s in house.shelves():
        if shelves is not None and s.id not in shelves:
            continue
        ids = [o.id for o in s.objects if o.model_id in held]
        if not ids:
            continue
        view = shelf_view(profile, render_shelf(renderer, profile, c, s, library))
        out += [i for i in ids if view.visibility(i) < profile.detector.min_visible and view.minimal_removals(i) is not None]
    return out


def ensure_hidden_held_out(house: House, library: ObjectLibrary, profile: Profile, world: ShelfWorld, renderer) -> Counter:
    from hms.objects.held_out import held_out_set

    stats: Counter = Counter()
    held = held_out_set(library, profile)
    if hidden_held_out(house, library, profile, renderer, held):
        return stats
    shelves = [s for _, s in house.shelves() if any(o.model_id in held for o in s.objects)]
    if not shelves:
        stats["test_house_without_held_out"] += 1
        return stats
    pool = ModelPool(house, library, profile)
    for k in range(profile.split.plant_attempts):
        shelf = shelves[k % len(shelves)]
        cands = sorted(o.id for o in shelf.objects if o.model_id in held)
        if not cands:
            continue
        rng = house_rng(profile.seed, house.split, house.index, stage=300 + k)
        target = cands[int(rng.integers(len(cands)))]
        place_shelf(house, shelf, rng, library, profile, world, pool, stats, plant=target)
        stats["plant_attempts"] += 1
        if (len(shelf.objects) >= profile.generation.objects_per_shelf[0]
                and hidden_held_out(house, library, profile, renderer, held, shelves={shelf.id})):
            stats["planted"] += 1
            prune_house(house, profile, stats)
            return stats
    stats["plant_failed"] += 1
    prune_house(house, profile, stats)
    return stats
