"""Storage layout sampling: rooms, containers in rooms, shelves, and the objects on each shelf.

One house is drawn from the priors of its split with a generator seeded by (profile seed, split,
house index), so houses are independent of each other and of how they are sharded. Per house:

1. each container of the priors is absent with its ``absent_prob``, else put in a room drawn from
   its room probabilities, and built from one of its label's parametric variants;
2. each of its prior shelves gets its categories; per category and side a number of objects
   (``objects_per_side`` for a half shelf, ``objects_per_whole_shelf`` for a whole one), kept
   within ``objects_per_shelf`` and within what the shelf area can hold (``max_fill``), but never
   below the shelf minimum: the smallest models fill up to it;
3. object models: never twice on one shelf (as the authors' generator), but a model may occur
   on several shelves of a house, so that a category with few models does not run out and
   every container of the priors can be stocked. Models not yet in the house are drawn first
   (a model repeats only once its category's models are all in the house). In test houses a
   held-out model occurs at most once, so that a test target's description names one object;
4. nothing is dropped here: which containers a house has follows the priors exactly (the
   ``layouts_valid`` check tests the rates). Only physics may leave out a shelf that it
   cannot fill to the minimum (counted in its report).

Unlike the authors' generator, a category may appear in several containers of one house (the
paper's text: the same container type in several rooms with different contents).
``generation.category_once_per_house`` is theirs: a category is stocked only on the first shelf
that draws it (containers in the priors' order), a shelf left with no category is dropped, and a
container left with no shelf; containers then drop out, and where a category stands no longer
follows the priors table that ``most_likely`` reads.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from hms.core.config import Profile
from hms.objects.library import ObjectLibrary, ObjectModel
from hms.world.containers import ContainerModel
from hms.world.priors import ROOMS, Priors
from hms.world.scene_graph import Container, House, ObjectInstance, Room, Shelf

SPLIT_CODE = {"train": 1, "test": 2}


def house_rng(seed: int, split: str, index: int, stage: int) -> np.random.Generator:
    """Independent stream per (seed, split, house, stage): reruns and shards agree."""
    return np.random.default_rng([seed, SPLIT_CODE[split], index, stage])


def pose_weights(model: ObjectModel, upright_prob: float) -> np.ndarray:
    """Probabilities of the model's stable poses as a person stocks a shelf: standing the way it
    was made with probability ``upright_prob`` (when it can), else as physics would drop it."""
    p = np.array([sp.probability for sp in model.stable_poses], dtype=float)
    up = np.array([sp.upright for sp in model.stable_poses])
    if up.any() and (~up).any():
        p = np.where(up, upright_prob * p / p[up].sum(), (1.0 - upright_prob) * p / p[~up].sum())
    return p / p.sum()


def expected_footprint(model: ObjectModel, upright_prob: float, scale: float = 1.0) -> float:
    w = pose_weights(model, upright_prob)
    return float(sum(wi * sp.footprint() for wi, sp in zip(w, model.stable_poses))) * scale**2


@dataclass
class LayoutStats:
    """What happened while sampling, summed over houses (asset metadata)."""

    counts: Counter = field(default_factory=Counter)

    def add(self, key: str, n: int = 1) -> None:
        self.counts[key] += n


def _ensure_held_out(rooms: dict, library: ObjectLibrary, held_ids: set[str], rng, stats: LayoutStats) -> None:
    """A test house must be able to hide a held-out object: swap one in if chance gave none."""
    held: dict[str, list[str]] = {}
    for m in sorted(held_ids):
        held.setdefault(library.get(m).category, []).append(m)
    shelves = [s for cs in rooms.values() for c in cs for s in c.shelves]
    objects = [o for s in shelves for o in s.objects]
    if any(o.model_id in held_ids for o in objects):
        return
    swappable = [o for o in objects if held.get(o.category)]
    if not swappable:
        return
    o = swappable[int(rng.integers(len(swappable)))]
    m = library.get(held[o.category][int(rng.integers(len(held[o.category])))])
    o.model_id, o.description, o.class_label = m.id, m.description, m.class_label
    stats.add("held_out_swapped_in")


def draw_order(rng, models: list[ObjectModel], house_uses: Counter, exclude: set[str]) -> list[ObjectModel]:
    """Models of one category in the order a shelf takes them: those least used in the house
    first (so a model repeats only when its category has run out), ties in random order;
    ``exclude`` (models already on the shelf, used held-out models) never."""
    keys = rng.random(len(models))
    order = sorted(range(len(models)), key=lambda i: (house_uses[models[i].id], keys[i]))
    return [models[i] for i in order if models[i].id not in exclude]


def _counts_for_shelf(rng, shelf_cats, profile: Profile) -> list[int]:
    g = profile.generation
    counts = []
    for side, _ in shelf_cats:
        lo, hi = g.objects_per_whole_shelf if side == "whole" else g.objects_per_side
        counts.append(int(rng.integers(lo, hi + 1)))
    lo, hi = g.objects_per_shelf
    while sum(counts) < lo:
        counts[int(np.argmin(counts))] += 1
    while sum(counts) > hi:
        counts[int(np.argmax(counts))] -= 1
    return counts


def sample_house(
    profile: Profile,
    priors: Priors,
    container_models: dict[str, list[ContainerModel]],
    library: ObjectLibrary,
    split: str,
    index: int,
    stats: LayoutStats | None = None,
) -> House:
    from hms.objects.held_out import held_out_set

    g = profile.generation
    rng = house_rng(profile.seed, split, index, stage=0)
    stats = stats or LayoutStats()
    by_cat = {c: sorted(ms, key=lambda m: m.id) for c, ms in sorted(library.by_category().items())}
    # in test houses a held-out model occurs at most once: the test target must be unambiguous
    once = held_out_set(library, profile) if split == "test" else set()
    uses: Counter = Counter()  # model id -> objects of it in the house so far
    stocked: set[str] = set()  # categories already on a shelf (generation.category_once_per_house)

    rooms: dict[str, list[Container]] = {}
    next_container = next_shelf = next_object = 0
    for cp in priors.containers:
        if rng.random() < cp.absent_prob:
            continue
        names = [r for r, _ in cp.rooms]
        probs = np.array([p for _, p in cp.rooms])
        room = names[int(rng.choice(len(names), p=probs / probs.sum()))]
        variants = container_models[cp.label]
        model = variants[int(rng.integers(len(variants)))]
        container = Container(
            id=f"c{next_container}",
            prior=cp.name,
            label=cp.label,
            variant=model.variant,
            size=(model.width, model.depth, model.height),
            volume=model.volume,
        )
        next_container += 1
        for sp in cp.shelves:
            geom = model.shelf(sp.slot)
            categories = list(sp.categories)
            if g.category_once_per_house:
                categories = [(side, cat) for side, cat in sp.categories if cat not in stocked]
                stocked |= {cat for _, cat in categories}
                stats.add("categories_already_in_house", len(sp.categories) - len(categories))
                if not categories:
                    stats.add("shelves_dropped_category_once")
                    continue
            counts = _counts_for_shelf(rng, categories, profile)
            stats.add("objects_asked", sum(counts))
            chosen: list[tuple[str, str, ObjectModel, float]] = []  # side, category, model, scale
            on_shelf: set[str] = set()
            spare: list[tuple[str, str, ObjectModel]] = []  # models not taken for lack of area
            for (side, cat), n in zip(categories, counts):
                region = geom.area * (1.0 if side == "whole" else 0.5)
                if cat in g.stackable_categories:
                    region *= 2.0  # flat objects of these categories may be piled two high
                order = draw_order(rng, by_cat.get(cat, []), uses, on_shelf | {m for m in once if uses[m]})
                if len(order) < n:
                    stats.add("category_short_of_models", n - len(order))
                    stats.add(f"short_of_models/{cat}", n - len(order))
                used_area, taken = 0.0, 0
                for m in order:
                    if taken >= n:
                        break
                    scale = float(rng.uniform(*g.scale_jitter))
                    area = expected_footprint(m, g.upright_prob, scale)
                    if used_area + area > g.max_fill * region and taken >= 1:
                        stats.add("shelf_area_full")
                        spare += [(side, cat, x) for x in order[order.index(m):]]
                        break
                    used_area += area
                    taken += 1
                    chosen.append((side, cat, m, scale))
                    on_shelf.add(m.id)
                    uses[m.id] += 1
            # never below the shelf minimum: fill up with the smallest models left over
            spare.sort(key=lambda t: (expected_footprint(t[2], g.upright_prob), t[2].id))
            for side, cat, m in spare:
                if len(chosen) >= g.objects_per_shelf[0]:
                    break
                if m.id in on_shelf or (m.id in once and uses[m.id]):
                    continue
                chosen.append((side, cat, m, float(rng.uniform(*g.scale_jitter))))
                on_shelf.add(m.id)
                uses[m.id] += 1
                stats.add("filled_to_shelf_minimum")
            if len(chosen) < g.objects_per_shelf[0]:
                stats.add("shelf_below_minimum")  # the categories have too few models: check refuses
            objects = []
            for side, cat, m, scale in chosen:
                objects.append(ObjectInstance(id=f"o{next_object}", model_id=m.id, category=cat,
                                              class_label=m.class_label, description=m.description,
                                              side=side, scale=scale))
                next_object += 1
            container.shelves.append(
                Shelf(
                    id=f"s{next_shelf}",
                    slot=sp.slot,
                    categories=categories,
                    width=geom.width,
                    depth=geom.depth,
                    clearance=geom.clearance,
                    thickness=geom.thickness,
                    board_z=geom.board_z,
                    objects=objects,
                )
            )
            next_shelf += 1
        if not container.shelves:  # every category of its shelves already in the house
            stats.add("containers_dropped_category_once")
            continue
        rooms.setdefault(room, []).append(container)
    if split == "test":
        _ensure_held_out(rooms, library, once, rng, stats)
    house = House(id=f"{split}_{index:05d}", split=split, index=index, seed=profile.seed)
    for k, label in enumerate(r for r in ROOMS if r in rooms):
        house.rooms.append(Room(id=f"r{k}", label=label, containers=rooms[label]))
    stats.add("houses")
    for key, n in house.counts().items():
        stats.add(key, n)
    return house
