"""The one sampler of training and of the Table I evaluation, as the paper trains.

Per scene graph a target: in training drawn from the graph's ``candidate_targets`` (hidden,
not held out), in test the graph's ``target``. Then per level (room, container, shelf) one
positive node (on the target's path) and one negative node, drawn among the children of the
previous level's two samples (rooms: among all rooms); then, on the target's shelf, one
detected object that occludes the target and one detected object that does not. Samples come
in positive/negative pairs: a level without a negative candidate (a house of one room) or a
shelf without both kinds of object adds no pair (its positive still leads to the next level),
so accuracy at threshold 0.5 is over balanced pairs, as Table I.

The objects of the two sampled shelves enter the batch (a shelf's vector aggregates all its
detected objects); the other shelves' objects are not needed for any sampled node's score.

Everything draws from one ``numpy.random.Generator``: the same seed gives the same samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from hms.learning.features import CONTAINER, ROOM, SHELF, GraphFeatures


@dataclass
class GraphSample:
    """The sampled nodes of one graph for one target."""

    graph: int  # index into the sampler's list of graphs
    target: str
    places: np.ndarray  # (K,) place indices, pairs (positive, negative) in level order
    place_labels: np.ndarray  # (K,) float32: 1 on the target's path
    objects: np.ndarray  # (0 or 2,) object indices: an occluder of the target, a non-occluder
    object_labels: np.ndarray  # float32
    shelves: np.ndarray | None  # shelves whose objects enter the batch (None: every shelf)


def sample_graph(g: GraphFeatures, graph: int, target: str, rng: np.random.Generator) -> GraphSample:
    """Positive/negative nodes per level for ``target`` (see the module docstring)."""
    info = g.targets[target]
    places: list[int] = []
    labels: list[float] = []
    candidates = g.level(ROOM)
    sampled = []
    for level in (ROOM, CONTAINER, SHELF):
        pos = int(info.path[level])
        negatives = candidates[candidates != pos]
        sampled = [pos]
        if len(negatives):
            neg = int(rng.choice(negatives))
            sampled.append(neg)
            places += [pos, neg]
            labels += [1.0, 0.0]
        if level < SHELF:
            candidates = np.concatenate([g.children(n) for n in sampled])
    on_shelf = g.shelf_objects(int(info.path[SHELF]))
    occluding = on_shelf[np.isin(on_shelf, info.occluders)]
    other = on_shelf[~np.isin(on_shelf, info.occluders)]
    objects: list[int] = []
    if len(occluding) and len(other):
        objects = [int(rng.choice(occluding)), int(rng.choice(other))]
    return GraphSample(
        graph=graph,
        target=target,
        places=np.array(places, dtype=np.int64),
        place_labels=np.array(labels, dtype=np.float32),
        objects=np.array(objects, dtype=np.int64),
        object_labels=np.array([1.0, 0.0][: len(objects)], dtype=np.float32),
        shelves=np.array(sampled, dtype=np.int64),
    )


def full_graph(g: GraphFeatures, graph: int, target: str) -> GraphSample:
    """Every node of a graph, no labels: to score a whole graph (the search)."""
    none = np.zeros(0, dtype=np.int64)
    return GraphSample(graph, target, none, none.astype(np.float32), none, none.astype(np.float32), None)


class Sampler:
    """Samples over a split's graphs: training batches, or evaluation draws."""

    def __init__(self, graphs: list[GraphFeatures], split: str, seed: int) -> None:
        if split not in ("train", "test"):
            raise ValueError(f"split must be train or test, not {split!r}")
        self.graphs = graphs
        self.split = split
        self.rng = np.random.default_rng(seed)
        self._order: list[int] = []  # the current pass's graphs still to draw (batches)
        # graphs that have something to search for
        self.usable = [i for i, g in enumerate(graphs) if self._targets(g)]
        if not self.usable:
            raise ValueError(f"no {split} graph has a target to sample")

    def _targets(self, g: GraphFeatures) -> list[str]:
        if self.split == "train":
            return [t for t in g.candidate_targets if t in g.targets]
        return [g.target] if g.target in g.targets else []

    def draw(self, graph: int) -> GraphSample:
        g = self.graphs[graph]
        options = self._targets(g)
        target = options[int(self.rng.integers(len(options)))] if self.split == "train" else options[0]
        return sample_graph(g, graph, target, self.rng)

    def batches(self, graphs_per_batch: int) -> Iterator[list[GraphSample]]:
        """Endless batches: the usable graphs in a fresh random order each pass."""
        while True:
            batch = []
            while len(batch) < graphs_per_batch:
                if not self._order:
                    self._order = [self.usable[i] for i in self.rng.permutation(len(self.usable))]
                batch.append(self.draw(self._order.pop(0)))
            yield batch

    # --- resuming an interrupted training run ------------------------------------------------

    def state(self) -> dict:
        """Everything the next batches depend on (its generator and the pass's remaining order)."""
        # plain ints, so that the resume state loads with torch.load(weights_only=True)
        return {"rng": self.rng.bit_generator.state, "order": [int(i) for i in self._order]}

    def restore(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self._order = list(state["order"])

    def evaluation(self, draws: int) -> list[GraphSample]:
        """``draws`` samples of every usable graph, graph by graph."""
        return [self.draw(i) for i in self.usable for _ in range(draws)]
