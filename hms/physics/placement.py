"""Place and settle every shelf of a house; writes the settled poses into the scene graph.

Objects are packed largest footprint first. An object that finds no free footprint, or fails
verification after settling, is re-placed; when its model cannot be placed at all it is replaced
by another model of the same category that is not on the shelf (models not yet in the house
first, smallest first; see :class:`ModelPool`), and only then dropped. Counts of each outcome go
into the shelf's ``settle`` report.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hms.core.config import Profile
from hms.layout.sampling import expected_footprint, house_rng
from hms.objects.library import ObjectLibrary
from hms.physics.proposal import Placement, propose
from hms.physics.world import ShelfWorld, settle
from hms.world.containers import ShelfGeometry, shelf_geometry
from hms.world.scene_graph import House, ObjectInstance, Pose, Shelf

_FOOTPRINTS: dict[tuple, float] = {}


def _footprint(model, upright_prob: float, scale: float = 1.0) -> float:
    """``layout.expected_footprint`` (the same value: its model part is cached per model)."""
    key = (model.id, upright_prob, tuple((sp.probability, sp.upright, sp.size) for sp in model.stable_poses))
    f = _FOOTPRINTS.get(key)
    if f is None:
        f = _FOOTPRINTS[key] = expected_footprint(model, upright_prob)
    return f * scale**2


class ModelPool:
    """The models a shelf of one house may still take, for replacements and top-ups.

    The layout rules (hms.layout): never a model twice on one shelf; a model may repeat on
    other shelves of the house, but models not yet in the house come first (smallest footprint
    first, so that they fit); a model in ``once`` (held-out models, in test houses) occurs at most
    once in the house. ``uses`` counts the objects of each model in the house.
    """

    def __init__(self, house: House, library: ObjectLibrary, profile: Profile, once: set[str] | None = None):
        """``once``: the held-out set of the library and profile (``split.held_out_set``) when the
        caller has it; test houses only."""
        from hms.objects.held_out import held_out_set

        self.library, self.upright = library, profile.generation.upright_prob
        if house.split != "test":
            once = set()
        elif once is None:
            once = held_out_set(library, profile)
        self.once = once
        self.uses: Counter = Counter(o.model_id for o in house.objects())
        self._by_category = library.by_category()

    def candidates(self, category: str, shelf: Shelf) -> list:
        on_shelf = {o.model_id for o in shelf.objects}
        models = [m for m in self._by_category.get(category, [])
                  if m.id not in on_shelf and not (m.id in self.once and self.uses[m.id] > 0)]
        return sorted(models, key=lambda m: (self.uses[m.id] > 0, _footprint(m, self.upright), m.id))

    def take(self, model_id: str) -> None:
        self.uses[model_id] += 1

    def give_back(self, model_id: str) -> None:
        self.uses[model_id] -= 1


class _ShelfPlacer:
    def __init__(self, profile: Profile, library: ObjectLibrary, geom: ShelfGeometry, shelf: Shelf, rng,
                 pool: ModelPool, stats: Counter):
        self.profile, self.library, self.geom, self.shelf, self.rng = profile, library, geom, shelf, rng
        self.pool, self.stats = pool, stats
        self.instances: dict[str, ObjectInstance] = {}

    def _try(self, key, model, scale, side, taken, centre=None) -> Placement | None:
        got = propose(self.rng, self.library, model, scale, side, self.geom, taken, self.profile.physics,
                      self.profile.generation, centre=centre)
        if got is None:
            return None
        R, pos, slot, h = got
        return Placement(key=key, model=model, scale=scale, side=side, rotation=R, position=pos, slot=slot, height=h)

    def place(self, inst: ObjectInstance, taken, centre=None) -> Placement | None:
        """Place an instance; replace its model by an unused one of its category if it cannot fit.

        ``centre`` (x_lo, x_hi, y_lo, y_hi) confines where its centre may go (planting)."""
        pl = self._try(inst.id, self.library.get(inst.model_id), inst.scale, inst.side, taken, centre)
        if pl is not None or centre is not None:
            return pl
        for m in self.pool.candidates(inst.category, self.shelf):
            pl = self._try(inst.id, m, inst.scale, inst.side, taken)
            if pl is not None:
                self.pool.take(m.id)
                self.pool.give_back(inst.model_id)  # the old one is free again
                inst.model_id, inst.description, inst.class_label = m.id, m.description, m.class_label
                self.stats["model_replaced"] += 1
                return pl
        return None

    def resample(self, failed: Placement, taken) -> Placement | None:
        self.stats["resampled_after_settling"] += 1
        return self.place(self.instances[failed.key], taken)


def place_house(house: House, library: ObjectLibrary, profile: Profile, world: ShelfWorld) -> Counter:
    """Settle all shelves of ``house`` in place (poses, settle reports); return outcome counts."""
    import copy

    from hms.objects.held_out import held_out_set

    stats: Counter = Counter()
    g = profile.generation
    once = held_out_set(library, profile) if house.split == "test" else set()
    for k, (_, shelf) in enumerate(house.shelves()):
        laid_out = copy.deepcopy(shelf.objects)
        for attempt, shrink in enumerate((1.0, *g.fit_scales)):
            if attempt:  # below the minimum: start over from the layout, every object smaller
                shelf.objects = copy.deepcopy(laid_out)
                stats["shelf_refit"] += 1
                stats[f"shelf_refit_at_scale/{shrink:g}"] += 1
            rng = house_rng(profile.seed, house.split, house.index, stage=100 + k + 10_000 * attempt)
            tried: Counter = Counter()  # outcomes of this attempt; only the last one's are kept
            last = attempt == len(g.fit_scales)
            place_shelf(house, shelf, rng, library, profile, world, ModelPool(house, library, profile, once), tried,
                        shrink=shrink, short_is_discarded=not last)
            if len(shelf.objects) >= g.objects_per_shelf[0] or last:
                break
            stats["refit_steps"] += tried["steps"]
        stats.update(tried)
    prune_house(house, profile, stats)
    return stats


def prune_house(house: House, profile: Profile, stats: Counter) -> None:
    """Leave out shelves below the minimum, then empty containers and rooms, so that settled
    houses keep the layout invariants."""
    g = profile.generation
    for room in house.rooms:
        for c in room.containers:
            kept = [s for s in c.shelves if len(s.objects) >= g.objects_per_shelf[0]]
            stats["shelves_dropped_below_minimum"] += len(c.shelves) - len(kept)
            c.shelves = kept
        room.containers = [c for c in room.containers if c.shelves]
    house.rooms = [r for r in house.rooms if r.containers]
    for k, r in enumerate(house.rooms):
        r.id = f"r{k}"


def place_shelf(house: House, shelf: Shelf, rng, library: ObjectLibrary, profile: Profile, world: ShelfWorld,
                pool: ModelPool, stats: Counter, plant: str | None = None, shrink: float = 1.0,
                short_is_discarded: bool = False) -> None:
    """Place, settle and verify one shelf; write the settled poses and report into ``shelf``.

    ``plant``: an object id to hide: it goes to the back half first, the shelf's object with the
    largest front silhouette right in front of it, then the rest as usual. ``shrink`` scales
    every object (``generation.fit_scales``). ``short_is_discarded``: the caller throws the
    result away when the shelf ends below the minimum (a refit follows), so a shelf already below
    it after settling skips the tests of the stored shelf (they only ever drop objects); the
    shelf's objects and report are then those of the settling alone.
    """
    g = profile.generation
    if shrink != 1.0:
        for o in shelf.objects:
            o.scale = round(o.scale * shrink, 6)
    geom = shelf_geometry(shelf)
    placer = _ShelfPlacer(profile, library, geom, shelf, rng, pool, stats)
    order = sorted(shelf.objects, key=lambda o: (-_footprint(library.get(o.model_id), g.upright_prob, o.scale), o.id))
    placements, taken, not_placed = [], [], []
    if plant is not None:
        target = next(o for o in order if o.id == plant)
        others = [o for o in order if o.id != plant]
        front = max(others, key=lambda o: (_silhouette(library.get(o.model_id), o.scale), o.id), default=None)
        order = [o for o in others if o is not front]
        placer.instances[target.id] = target
        pl = placer.place(target, taken, centre=(-geom.width / 2, geom.width / 2, 0.1 * geom.depth, geom.depth / 2))
        if pl is None:
            order = [target] + ([front] if front else []) + order
        else:
            placements.append(pl)
            taken.append(pl.slot)
            if front is not None:
                placer.instances[front.id] = front
                x0, x1, y0, _ = pl.slot.footprint
                pf = placer.place(front, taken, centre=(x0, x1, -geom.depth / 2, y0))
                if pf is None:
                    order = [front] + order
                else:
                    placements.append(pf)
                    taken.append(pf.slot)
    for inst in order:
        placer.instances[inst.id] = inst
        pl = placer.place(inst, taken)
        if pl is None:
            not_placed.append(inst.id)
            continue
        placements.append(pl)
        taken.append(pl.slot)
    stats["objects"] += len(shelf.objects)
    stats["no_free_footprint"] += len(not_placed)
    # top up to the shelf minimum with models of the shelf's categories not on it (see ModelPool);
    # place() swaps in the next candidate when one does not fit
    next_id = 1 + max((int(o.id[1:]) for o in house.objects()), default=-1)
    full = set()
    while len(placements) < g.objects_per_shelf[0] and len(full) < len(shelf.categories):
        for side, cat in shelf.categories:
            if len(placements) >= g.objects_per_shelf[0] or (side, cat) in full:
                continue
            cands = pool.candidates(cat, shelf)
            if not cands:
                full.add((side, cat))
                continue
            m = cands[0]
            pool.take(m.id)
            inst = ObjectInstance(id=f"o{next_id}", model_id=m.id, category=cat, class_label=m.class_label,
                                  description=m.description, side=side,
                                  scale=round(float(rng.uniform(*g.scale_jitter)) * shrink, 6))
            placer.instances[inst.id] = inst
            shelf.objects.append(inst)  # on the shelf while placed: no candidate repeats its model
            pl = placer.place(inst, taken)
            if pl is None:
                shelf.objects.remove(inst)
                pool.give_back(inst.model_id)
                full.add((side, cat))
                continue
            placements.append(pl)
            taken.append(pl.slot)
            next_id += 1
            stats["topped_up"] += 1
    settled, report = settle(world, placements, geom, library, profile.physics, placer.resample)
    for reason, n in report.failures.items():
        stats[f"failed_{reason}"] += n
    # per category: objects, verification failures (resampled), no footprint or dropped
    kept = {pl.key for pl in settled}
    for key, inst in placer.instances.items():
        stats[f"category/{inst.category}/objects"] += 1
        stats[f"category/{inst.category}/lost"] += key not in kept
    for key in report.failed_keys:
        stats[f"category/{placer.instances[key].category}/failed"] += 1
    stats["settled"] += len(settled)
    stats["dropped"] += len(report.dropped) + len(not_placed)
    stats["shelves"] += 1
    stats["steps"] += report.steps
    final = {pl.key: pl for pl in settled}
    for o in shelf.objects:  # what did not make it frees its model for replacements and top-ups
        if o.id not in final:
            pool.give_back(o.model_id)
    shelf.objects = [o for o in shelf.objects if o.id in final]
    for o in shelf.objects:
        pl = final[o.id]
        o.pose = _stored_pose(pl)
    # what is stored must hold when rebuilt from the file (as the asset check does): objects that
    # rock or creep there (thin or curved ones on few contacts) are dropped
    doomed = short_is_discarded and len(shelf.objects) < g.objects_per_shelf[0]
    unstable = set() if doomed else _unstable(world, geom, library, profile, shelf)
    if unstable:
        for o in shelf.objects:
            if o.id in unstable:
                pool.give_back(o.model_id)
        shelf.objects = [o for o in shelf.objects if o.id not in unstable]
        report.dropped += sorted(unstable)
        stats["dropped_unstable_when_rebuilt"] += len(unstable)
        stats["dropped"] += len(unstable)
    rep = report.as_dict()
    rep["not_placed"] = not_placed
    if shrink != 1.0:
        rep["scaled_to_fit"] = shrink
    if plant is not None:
        rep["planted"] = plant
    shelf.settle = rep


def _stored_pose(pl) -> Pose:
    from hms.world.scene_graph import FLOAT_DIGITS

    pos = tuple(round(float(v), FLOAT_DIGITS) for v in pl.final_position)
    q = _canonical(pl.final_orientation)
    return Pose(pos, tuple(round(float(v), FLOAT_DIGITS) for v in q))


def _unstable(world, geom, library, profile, shelf, rounds: int = 3) -> set[str]:
    """Objects the stored shelf cannot keep, found on the stored poses and dropped until the rest
    holds (what the asset checks test, from the file):

    - objects the camera does not see at all (``hms.vision.observe.unseen_objects``);
    - objects that move when the shelf is rebuilt from its poses: over the rebuild test's steps,
      or, the test extended while anything still moves, farther than ``AT_REST_MOTION`` /
      ``AT_REST_TILT`` from the stored pose within ``AT_REST_SECONDS`` (slow topples);
    - objects nothing carries, or piled higher than ``generation.max_pile``
      (``hms.physics.supports``).

    Dropping one may unsettle others (a pile's top loses its base), so the tests repeat on what
    is left until it all holds; ``rounds`` is kept for callers, the loop ends when nothing moves.
    """
    from hms.physics.supports import unsupported
    from hms.physics.world import AT_REST_MOTION, AT_REST_TILT, REST_TEST_MOTION, rebuild_test
    from hms.vision.observe import unseen_objects

    out: set[str] = unseen_objects(geom, library, profile, shelf.objects)
    for _ in range(len(shelf.objects) + 1):
        objs = [(o.id, library.get(o.model_id), o.scale, o.pose.position, o.pose.orientation)
                for o in shelf.objects if o.id not in out]
        if not objs:
            break
        bad = {r.key for r in rebuild_test(world, geom, library, profile.physics, objs, extend=True)
               if r.moved > REST_TEST_MOTION or r.drift > AT_REST_MOTION or r.turn > AT_REST_TILT}
        if not bad:
            bad = set(unsupported(library, objs, profile.generation.max_pile))
        if not bad:
            break
        out |= bad
    return out


def _silhouette(model, scale: float) -> float:
    """Front area (width x height) of the model standing upright: how much it can hide."""
    x, _, z = model.extents
    return x * z * scale**2


def _canonical(q: np.ndarray) -> np.ndarray:
    return -q if q[3] < 0 else q
