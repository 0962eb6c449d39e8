"""Non-learned scores for Table I, defined as the authors' code defines them.

Each baseline scores the same sampled pairs as the models (:mod:`hms.learning.sampler`) and
returns :class:`~hms.learning.evaluate.SampleScores`, so :func:`~hms.learning.evaluate.
table1_accuracy` measures it over exactly the same nodes. Columns a baseline does not cover
(``nearest`` has no container score) are ``None``.

- ``word_vector_similarity``: the raw cosine of a node's label vector and the target's
  description vector (rooms: the room label; containers: their label; shelves: "shelf";
  objects: the detector's class label). Thresholded at 0.5 like every score.
- ``nearest``: objects closer to the camera first: -y of the object's settled position (the
  camera looks along +y), min-max normalised over the detected objects of its shelf.
- ``largest``: objects with the largest visible box first: box width x height in the image,
  min-max normalised over the detected objects of its shelf.
- ``most_likely`` (the authors'): from the training priors, for the target's category,
  P(room | category) and P(container label | category), each summed over the container types
  that list the category, weighted by each type's presence (1 - absent_prob), normalised over
  the rooms and over the four labels; every shelf scores 1.0.
- ``most_likely_by_type`` (stronger, beyond the paper; clearly not what the agent knows): a
  container scores 1.0 when its storage prior type lists the target's category on any shelf, a
  shelf when its slot lists it, else 0.0; rooms as ``most_likely``. On data generated from the
  same priors this is nearly an oracle: it uses the generator's own container types.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Callable

import numpy as np

from hms.learning.evaluate import SampleScores
from hms.learning.features import CONTAINER, ROOM, SHELF, GraphFeatures
from hms.learning.sampler import GraphSample
from hms.world.priors import Priors
from hms.world.scene_graph import House


def text_cosine(a: np.ndarray, b: np.ndarray) -> float:
    """The cosine of two text vectors, one pair at a time: the same two vectors give the same
    value wherever they occur (in one matrix product, a row's rounding depends on where it is:
    on ``paper``, two places with one label got different scores in 21 of 100 houses with GloVe
    and 44 with MiniLM, so a tie went by float noise instead of the house's order)."""
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return float(a @ b / (na * nb)) if na > 0 and nb > 0 else 0.0


def _minmax(values: np.ndarray) -> np.ndarray:
    lo, hi = float(values.min()), float(values.max())
    return np.ones_like(values) if hi - lo < 1e-12 else (values - lo) / (hi - lo)


class _House:
    """What the baselines read of one house beside its features."""

    def __init__(self, house: House) -> None:
        self.house = house
        self.inferred: dict[str, str] = {}  # target -> the category a classifier read (category_of)
        self.objects = {o.id: o for o in house.objects()}
        self.place: dict[str, tuple[str, str | None, str | None, str | None]] = {}  # key -> room, label, prior, slot
        for r in house.rooms:
            self.place[r.id] = (r.label, None, None, None)
            for c in r.containers:
                self.place[f"{r.id}/{c.id}"] = (r.label, c.label, c.prior, None)
                for s in c.shelves:
                    self.place[f"{r.id}/{c.id}/{s.id}"] = (r.label, c.label, c.prior, s.slot)


def most_likely_tables(priors: Priors) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Per category: P(room | category) and P(container label | category) from the priors."""
    room: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    label: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for cp in priors.containers:
        w = 1.0 - cp.absent_prob
        for cat in {c for sp in cp.shelves for _, c in sp.categories}:
            for r, p in cp.rooms:
                room[cat][r] += w * p
            label[cat][cp.label] += w

    def norm(t):
        out = {}
        for cat, d in t.items():
            z = sum(d.values())
            out[cat] = {k: v / z for k, v in d.items()} if z > 0 else {}
        return out
    return norm(room), norm(label)


def _slots_listing(priors: Priors) -> dict[str, dict[str, set[str]]]:
    """prior type -> slot -> categories on that slot."""
    return {cp.name: {sp.slot: {c for _, c in sp.categories} for sp in cp.shelves} for cp in priors.containers}


PlaceScore = Callable[[GraphFeatures, _House, int, str], float]
ObjectScore = Callable[[GraphFeatures, _House, np.ndarray, int, str], float]


def _scores(info: list[_House], graphs: list[GraphFeatures], samples: list[GraphSample],
            place: PlaceScore | None, obj: ObjectScore | None) -> list[SampleScores]:
    out = []
    for s in samples:
        g, hi = graphs[s.graph], info[s.graph]
        p = np.array([place(g, hi, int(i), s.target) if place else np.nan for i in s.places], dtype=np.float64)
        o = np.zeros(len(s.objects))
        for k, i in enumerate(s.objects):
            on_shelf = g.shelf_objects(int(g.obj_shelf[i]))
            o[k] = obj(g, hi, on_shelf, int(i), s.target) if obj else np.nan
        out.append(SampleScores(p, o))
    return out


def baseline_scores(name: str, graphs: list[GraphFeatures], houses: list[House], samples: list[GraphSample],
                    train_priors: Priors, category_of: Callable[[House, str], str] | None = None
                    ) -> tuple[list[SampleScores], tuple[bool, bool]]:
    """Scores of baseline ``name`` for ``samples``, and which columns (container, object) it has.

    ``graphs[i]`` must be the features of ``houses[i]`` (the order the sampler indexes).
    ``category_of(house, target)``: the target's category the ``most_likely`` baselines are given
    (default: the true one, as the authors' code; :func:`hms.learning.ceilings.inferred_category`:
    the one a text classifier reads in the description)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r} (have {', '.join(BASELINES)})")
    room_p, label_p = most_likely_tables(train_priors)
    slots = _slots_listing(train_priors)

    def category(h: _House, target: str) -> str:
        if category_of is None:
            return h.objects[target].category
        if target not in h.inferred:
            h.inferred[target] = category_of(h.house, target)
        return h.inferred[target]

    def wv_place(g, h, i, t):
        return text_cosine(g.place_text[i], g.targets[t].text)

    def wv_obj(g, h, on_shelf, i, t):
        return text_cosine(g.obj_text[i], g.targets[t].text)

    def nearest(g, h, on_shelf, i, t):
        y = np.array([-h.objects[g.obj_ids[j]].pose.position[1] for j in on_shelf])
        return float(_minmax(y)[list(on_shelf).index(i)])

    def largest(g, h, on_shelf, i, t):
        a = np.array([g.obj_bbox[j, 2] * g.obj_bbox[j, 3] for j in on_shelf])
        return float(_minmax(a)[list(on_shelf).index(i)])

    def ml_place(g, h, i, t):
        cat = category(h, t)
        room, label, _, _ = h.place[g.place_keys[i]]
        lvl = int(g.place_level[i])
        if lvl == ROOM:
            return room_p.get(cat, {}).get(room, 0.0)
        if lvl == CONTAINER:
            return label_p.get(cat, {}).get(label, 0.0)
        return 1.0

    def ml_type_place(g, h, i, t):
        cat = category(h, t)
        lvl = int(g.place_level[i])
        room, _, prior, slot = h.place[g.place_keys[i]]
        if lvl == ROOM:
            return room_p.get(cat, {}).get(room, 0.0)
        by_slot = slots.get(prior, {})
        if lvl == CONTAINER:
            return 1.0 if any(cat in cats for cats in by_slot.values()) else 0.0
        assert lvl == SHELF
        return 1.0 if cat in by_slot.get(slot, set()) else 0.0

    table = {
        "word_vector_similarity": (wv_place, wv_obj),
        "nearest": (None, nearest),
        "largest": (None, largest),
        "most_likely": (ml_place, None),
        "most_likely_by_type": (ml_type_place, None),
    }
    place, obj = table[name]
    return _scores([_House(h) for h in houses], graphs, samples, place, obj), (place is not None, obj is not None)


BASELINES = ("word_vector_similarity", "nearest", "largest", "most_likely", "most_likely_by_type")
