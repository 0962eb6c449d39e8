"""Information ceilings for both of Table I's columns, and the category a description implies.

A row of Table I scores sampled place nodes (a room, a container or a shelf, each paired with a
negative sibling: :mod:`hms.learning.sampler`) as "on the target's path" or not. Whatever a
scorer learns, it can only be as right as its inputs allow. This module measures that limit
for the inputs HMS has of a place, without the images and the objects on shelves:

- a place's **description**: its level, its room's label, and for a container or a shelf the
  container's label and its volume (in one of ``VOLUME_BINS`` bins: quantiles of the training
  containers' volumes), with the target's category;
- the **ceiling** for those inputs is the Bayes classifier: for a description, the share of the
  training graphs' sampled nodes with that description that lay on the target's path
  (``CEILING_DRAWS`` sampler draws per training graph, the sampler of training and of Table I).
  It scores a test node by that share, thresholded at 0.5 like every row; a description never
  seen in training scores 0.5, i.e. "no".

The object column is bounded the same way (:class:`ObjectCeiling`): a sampled object (an
occluder of the target on its shelf, paired with a non-occluder of the same shelf) is described
by what HMS has of it without the image, its class label and its visible box (the box's area,
and the area relative to the shelf's other detections, each in ``OBJECT_BINS`` bins), with the
target's category; the Bayes classifier of those descriptions is estimated from the training
graphs' sampled objects, backing off to coarser descriptions where a cell has fewer than
``MIN_CELL`` samples.

With the category **given**, the ceiling is the data's own ambiguity: what no reader of the
description could remove. With the category **inferred** from the description by a text
classifier trained on the training targets' descriptions (:class:`DescriptionClassifier`: the
category whose mean description vector is nearest in cosine; the held-out test targets are
text it has not seen), the difference is what reading
the description costs. ``most_likely`` given the inferred category is the fair version of the
authors' baseline, which is handed the true category.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from hms.learning.evaluate import SampleScores
from hms.learning.features import CONTAINER, ROOM, SHELF, GraphFeatures, place_rows
from hms.learning.sampler import GraphSample, Sampler
from hms.learning.text import TextVectors
from hms.world.scene_graph import House

#: volume bins of the ceiling's place description (quantiles of the training containers' volumes)
VOLUME_BINS = 4
#: sampler draws per training graph from which the ceiling's frequencies are estimated
CEILING_DRAWS = 50
#: bins of each box feature of the object ceiling's description (:class:`ObjectDescriber`)
OBJECT_BINS = 4
#: fewest training samples a cell of the object ceiling needs to answer (else it backs off)
MIN_CELL = 10


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


@dataclass(frozen=True)
class DescriptionClassifier:
    """Description -> category: the category whose mean (unit) description vector over the
    training targets is nearest in cosine. Each distinct description counts once, however many
    houses hold its model.

    It is fit on the descriptions HMS learns to read: each training house's candidate targets
    (models not held out). A held-out model appears in training houses too, but never as a
    target there, so its description is not among them: the classifier reads the test targets
    as unseen text, as HMS does."""

    encoder: str
    categories: tuple[str, ...]
    centroids: np.ndarray  # (C, dim) unit vectors, in ``categories``' order

    @classmethod
    def fit(cls, houses: list[House], text: TextVectors) -> "DescriptionClassifier":
        by_category: dict[str, dict[str, np.ndarray]] = defaultdict(dict)
        for h in houses:
            targets = set(h.candidate_targets or ())
            for o in h.objects():
                if o.id in targets:
                    by_category[o.category][o.description] = text[o.description]
        categories = tuple(sorted(by_category))
        centroids = np.stack([_unit(np.stack([by_category[c][d] for d in sorted(by_category[c])]).astype(np.float64))
                              .mean(axis=0) for c in categories])
        return cls(text.encoder, categories, _unit(centroids))

    def ranked(self, vector: np.ndarray) -> list[str]:
        """The categories, most likely first (ties: alphabetical)."""
        sims = self.centroids @ _unit(np.asarray(vector, dtype=np.float64))
        return [self.categories[i] for i in np.lexsort((np.arange(len(sims)), -sims))]

    def predict(self, vector: np.ndarray) -> str:
        return self.ranked(vector)[0]


def _target(house: House, target: str):
    return next(o for o in house.objects() if o.id == target)


def held_out_targets(houses: list[House]) -> list[tuple[str, str]]:
    """(description, category) of every distinct test target: held-out models by construction."""
    out = {}
    for h in houses:
        if h.target is not None:
            o = _target(h, h.target)
            out[o.description] = o.category
    return sorted(out.items())


def description_accuracy(classifier: DescriptionClassifier, targets: list[tuple[str, str]],
                         text: TextVectors) -> dict:
    """Top-1 and top-3 accuracy of ``classifier`` on ``targets`` ((description, category) pairs)."""
    ranks = [classifier.ranked(text[d]).index(c) if c in classifier.categories else len(classifier.categories)
             for d, c in targets]
    n = max(1, len(ranks))
    return {"encoder": classifier.encoder, "descriptions": len(ranks),
            "top1": round(sum(r < 1 for r in ranks) / n, 4), "top3": round(sum(r < 3 for r in ranks) / n, 4)}


class PlaceDescriber:
    """A place node's description (see the module docstring), volume bins fitted on training houses."""

    def __init__(self, train_houses: list[House]) -> None:
        volumes = [float(np.prod(c.size)) for h in train_houses for r in h.rooms for c in r.containers]
        qs = np.linspace(0, 1, VOLUME_BINS + 1)[1:-1]
        self.edges = np.quantile(volumes, qs) if volumes else np.zeros(0)

    def describe(self, house: House) -> dict[str, tuple]:
        """place key -> (level, room label, container label, volume bin) of every place of ``house``."""
        rows, _ = place_rows(house)
        out = {}
        for key, level, parent, label, volume in rows:
            if level == ROOM:
                out[key] = (ROOM, label, None, None)
            elif level == CONTAINER:
                out[key] = (CONTAINER, rows[parent][3], label, int(np.searchsorted(self.edges, volume, side="right")))
            else:
                _, room, container, vbin = out[rows[parent][0]]
                out[key] = (SHELF, room, container, vbin)
        return out


def true_category(house: House, target: str) -> str:
    """``category_of`` as the authors' code: the target's true category."""
    return _target(house, target).category


class PlaceCeiling:
    """The Bayes classifier of place descriptions and the target's category, from training frequencies."""

    def __init__(self, train_graphs: list[GraphFeatures], train_houses: list[House], seed: int,
                 draws: int = CEILING_DRAWS) -> None:
        self.describer = PlaceDescriber(train_houses)
        self.counts: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])  # key -> [on the path, all]
        described = [self.describer.describe(h) for h in train_houses]
        for s in Sampler(train_graphs, "train", seed).evaluation(draws):
            g, places = train_graphs[s.graph], described[s.graph]
            category = true_category(train_houses[s.graph], s.target)
            for i, label in zip(s.places, s.place_labels):
                c = self.counts[(places[g.place_keys[int(i)]], category)]
                c[0] += int(label > 0.5)
                c[1] += 1

    def score(self, description: tuple, category: str) -> float:
        on_path, n = self.counts.get((description, category), (0, 0))
        return on_path / n if n else 0.5

    def scores(self, graphs: list[GraphFeatures], houses: list[House], samples: list[GraphSample],
               category_of) -> list[SampleScores]:
        """Scores of ``samples``' place nodes; ``category_of(house, target)``: the category the
        ceiling is given (the true one, or the one a classifier reads in the description)."""
        described = [self.describer.describe(h) for h in houses]
        out = []
        for s in samples:
            g, places, cat = graphs[s.graph], described[s.graph], category_of(houses[s.graph], s.target)
            p = np.array([self.score(places[g.place_keys[int(i)]], cat) for i in s.places], dtype=np.float64)
            out.append(SampleScores(p, np.full(len(s.objects), np.nan)))
        return out


class ObjectDescriber:
    """A detected object's description for the object ceiling: its class label, the bin of its
    visible box's area (quantiles of the training objects' areas) and the bin of that area
    min-max normalised over the detected objects of its shelf (the ``largest`` baseline's score,
    in ``OBJECT_BINS`` equal bins), fitted on training graphs."""

    def __init__(self, train_graphs: list[GraphFeatures]) -> None:
        areas = np.concatenate([g.obj_bbox[:, 2] * g.obj_bbox[:, 3] for g in train_graphs] or [np.zeros(0)])
        qs = np.linspace(0, 1, OBJECT_BINS + 1)[1:-1]
        self.edges = np.quantile(areas, qs) if len(areas) else np.zeros(0)

    def describe(self, g: GraphFeatures, i: int) -> tuple[str, int, int]:
        area = g.obj_bbox[:, 2] * g.obj_bbox[:, 3]
        on_shelf = area[g.obj_shelf == g.obj_shelf[i]]
        span = float(on_shelf.max() - on_shelf.min())
        relative = (area[i] - on_shelf.min()) / span if span > 0 else 0.0
        return (g.obj_labels[i], int(np.searchsorted(self.edges, area[i], side="right")),
                min(OBJECT_BINS - 1, int(relative * OBJECT_BINS)))


class ObjectCeiling:
    """The Bayes classifier of an object's description (:class:`ObjectDescriber`) and the
    target's category, "occludes the target?", from the training graphs' sampled objects. A
    description with fewer than ``MIN_CELL`` training samples with this category backs off to
    the description alone, then to the two box bins alone (fewer still: 0.5, "no")."""

    def __init__(self, train_graphs: list[GraphFeatures], train_houses: list[House], seed: int,
                 draws: int = CEILING_DRAWS) -> None:
        self.describer = ObjectDescriber(train_graphs)
        self.counts: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])  # key -> [occluders, all]
        for s in Sampler(train_graphs, "train", seed).evaluation(draws):
            g = train_graphs[s.graph]
            category = true_category(train_houses[s.graph], s.target)
            for i, label in zip(s.objects, s.object_labels):
                for key in self._keys(self.describer.describe(g, int(i)), category):
                    c = self.counts[key]
                    c[0] += int(label > 0.5)
                    c[1] += 1

    @staticmethod
    def _keys(description: tuple[str, int, int], category: str) -> list[tuple]:
        """The cells of a description, finest first (the back-off order)."""
        return [("category", category, *description), ("label", *description), ("box", *description[1:])]

    def score(self, description: tuple[str, int, int], category: str) -> float:
        for key in self._keys(description, category):
            occluders, n = self.counts.get(key, (0, 0))
            if n >= MIN_CELL:
                return occluders / n
        return 0.5

    def scores(self, graphs: list[GraphFeatures], houses: list[House], samples: list[GraphSample],
               category_of) -> list[np.ndarray]:
        """Scores of ``samples``' object nodes (one array per sample), ``category_of`` as
        :meth:`PlaceCeiling.scores`."""
        return [np.array([self.score(self.describer.describe(graphs[s.graph], int(i)),
                                     category_of(houses[s.graph], s.target)) for i in s.objects], dtype=np.float64)
                for s in samples]


def category_reader(classifier: DescriptionClassifier, text: TextVectors):
    """description -> the category ``classifier`` reads in it (``target_text: inferred_category``)."""
    cache: dict[str, str] = {}

    def read(description: str) -> str:
        if description not in cache:
            cache[description] = classifier.predict(text[description])
        return cache[description]
    return read


def inferred_category(classifier: DescriptionClassifier, text: TextVectors):
    """``category_of`` reading the target's description with ``classifier``."""
    def category_of(house: House, target: str) -> str:
        return classifier.predict(text[_target(house, target).description])
    return category_of
