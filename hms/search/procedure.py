"""The HMS search procedure (Kurenkov et al. 2021, section IV-C): greedy, depth first, in passes.

One pass:

1. Rank the rooms by the container policy's score, highest first (ties: the house's order).
   Enter each in turn; in a room rank its containers and open each in turn; in a container rank
   its shelves and look at each in turn.
2. At a shelf, while the target is not found: score the visible objects with the object policy
   and remove the highest-scoring one (ties: the detector's order). The shelf is left when no
   object is visible, or when a thresholded (learned) object policy's best score is below the
   object level's threshold (see :mod:`hms.search.policies`).
3. Skip thresholds, one per level (rooms, containers, shelves, objects), start at
   ``initial_threshold`` (0.1). A node whose score is below its level's threshold is skipped with
   every lower-ranked sibling, and the threshold drops to that node's score, so the next pass
   explores it.

When a pass ends without the target, the next pass starts from the rooms again with the lowered
thresholds; removed objects stay removed. Every pass either finds the target, lowers a threshold
to a skipped node's score or removes an object, and there are finitely many of each, so the
search ends; ``max_actions`` bounds it besides (a bounded episode is reported, not hidden).
A model's scores are recomputed only where the observed graph changes: shelf by shelf, each
shelf state once per house (see :class:`hms.search.policies.ModelScores`).

Differences from the authors' ``eval_search.py``, deliberate: by default the thresholds are reset
for each episode (theirs carried over from one test graph to the next: ``search.thresholds:
carried`` does that, passing an episode's final thresholds to the next one), and the room
threshold drops at once like the others (theirs at the next pass: the same search, since the
pass ends there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

from hms.search.env import Action, SearchEnv
from hms.search.policies import EpisodePolicies

LEVELS = ("room", "container", "shelf", "object")


@dataclass
class EpisodeResult:
    """One search: what it did and how it ended."""

    house: str
    target: str
    row: str  # container policy
    column: str  # object policy
    found: bool
    actions: list[Action]
    passes: int
    bound_hit: bool  # stopped by max_actions
    thresholds: list[float] = field(default_factory=list)  # per level, at the end

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    def counts(self) -> dict[str, int]:
        out = {k: 0 for k in ("enter_room", "open_container", "look_shelf", "remove_object")}
        for a in self.actions:
            out[a.kind] += 1
        return out


class _Stop(Exception):
    """The episode is over: the target was found or the action bound reached."""


#: called at every decision on a shelf with (env, shelf, detections, their scores): what the
#: agent sees and how it rates it (figures and episode logs)
ViewHook = Callable[[SearchEnv, str, list, list], None]


def run_search(env: SearchEnv, policies: EpisodePolicies, initial_threshold: float | Sequence[float] = 0.1,
               max_actions: int = 1000, on_view: ViewHook | None = None) -> EpisodeResult:
    """Search ``env``'s house for its target with ``policies`` (see the module docstring).
    ``initial_threshold``: every level's threshold at the start, or one per level (``LEVELS``;
    an earlier episode's ``thresholds``, carried)."""
    if isinstance(initial_threshold, (int, float)):
        thresholds = [float(initial_threshold)] * len(LEVELS)
    else:
        thresholds = [float(t) for t in initial_threshold]
        if len(thresholds) != len(LEVELS):
            raise ValueError(f"initial_threshold: one per level ({', '.join(LEVELS)}), got {len(thresholds)}")
    passes = 0

    def budget() -> None:
        if env.found or env.n_actions >= max_actions:
            raise _Stop

    def ranked(keys: list[str]) -> list[tuple[str, float]]:
        scored = [(k, policies.place_score(k)) for k in keys]
        return sorted(scored, key=lambda ks: -ks[1])  # stable: ties keep the house's order

    def explore(keys: list[str], level: int) -> bool:
        """Visit ``keys`` (siblings) in rank order; True if anything changed (a threshold, an object)."""
        changed = False
        for key, score in ranked(keys):
            if score < thresholds[level]:
                thresholds[level] = score
                return True
            budget()
            if level == 0:
                env.enter_room(key, score)
            elif level == 1:
                env.open_container(key, score)
            else:
                env.look_shelf(key, score)
                budget()
                changed |= search_shelf(key)
                continue
            changed |= explore(env.children(key), level + 1)
        return changed

    def search_shelf(shelf: str) -> bool:
        changed = False
        while True:
            detections = env.detections(shelf)
            if not detections:
                return changed
            scores = policies.object_scores(shelf, detections)
            if on_view is not None:
                on_view(env, shelf, detections, scores)
            best = max(range(len(scores)), key=lambda i: (scores[i], -i))  # ties: the detector's order
            if policies.thresholded and scores[best] < thresholds[3]:
                thresholds[3] = scores[best]
                return True
            budget()
            env.remove_object(detections[best].id, scores[best])
            changed = True
            budget()

    try:
        while True:
            passes += 1
            if not explore(env.data.rooms, 0):
                break  # nothing left to try: cannot happen while a removal sequence exists
            budget()
    except _Stop:
        pass
    return EpisodeResult(env.house.id, env.house.target, policies.row, policies.column, env.found, list(env.actions),
                         passes, (not env.found) and env.n_actions >= max_actions, thresholds)
