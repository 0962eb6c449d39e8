"""The train/test split of targets: held-out models and per-house targets.

One model per category (``split.held_out_per_category``) is held out: it may appear in any
house, but it is a search target only in test houses. Every target starts hidden (below the
detector's threshold), can be found (a feasible removal sequence exists) and is the only object
of its model in its house, so that its description names it alone. Train houses list their
candidate targets (such objects of models not held out; training draws among them); each test
house names one target, such an object of a held-out model.
"""

from __future__ import annotations

import numpy as np

from hms.world.scene_graph import House


def target_candidates(house: House, min_visible: float) -> list:
    """Objects that can be a search target: hidden at the start (below the detector's threshold),
    findable (a feasible removal sequence exists) and unambiguous (the only object of its model,
    hence of its description, in the house)."""
    from collections import Counter

    uses = Counter(o.model_id for o in house.objects())
    return [o for o in house.objects()
            if o.visibility is not None and o.visibility < min_visible and o.removals is not None
            and uses[o.model_id] == 1]


def assign_targets(house: House, held_out: set[str], rng: np.random.Generator, min_visible: float) -> None:
    """Train: candidates = target candidates of models not held out. Test: the target is a
    target candidate of a held-out model (drawn among them). See :func:`target_candidates`."""
    cands = target_candidates(house, min_visible)
    if house.split == "train":
        house.candidate_targets = [o.id for o in cands if o.model_id not in held_out]
        house.target = None
    else:
        ids = [o.id for o in cands if o.model_id in held_out]
        house.candidate_targets = ids
        house.target = str(rng.choice(ids)) if ids else None
