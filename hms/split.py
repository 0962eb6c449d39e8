"""The train/test split of targets: held-out models and per-house targets.

One model per category (``split.held_out_per_category``) is held out: it may appear in any
house, but it is a search target only in test houses. Every target starts hidden (below the
detector's threshold). Train houses list their candidate targets (hidden objects of models not
held out; training draws among them); each test house names one target, a hidden held-out
object.
"""

from __future__ import annotations

import numpy as np

from hms.config import Profile
from hms.scene_graph import House


def held_out_models(library, profile: Profile) -> dict[str, list[str]]:
    """Per category the models that are targets only in test houses (seeded, distinct models)."""
    rng = np.random.default_rng([profile.seed, 7001])
    out = {}
    for cat, models in sorted(library.by_category().items()):
        distinct = sorted(m.id for m in models if m.variant_of is None)
        k = min(profile.split.held_out_per_category, max(0, len(distinct) - 1))
        out[cat] = sorted(str(x) for x in rng.choice(distinct, size=k, replace=False)) if k else []
    return out


def held_out_set(library, profile: Profile) -> set[str]:
    """Held-out models and their variants (a recoloured copy of a held-out model is held out too)."""
    held = {m for ms in held_out_models(library, profile).values() for m in ms}
    return held | {m.id for m in library.models if m.variant_of in held}


def assign_targets(house: House, held_out: set[str], rng: np.random.Generator, min_visible: float) -> None:
    """Train: candidates = hidden objects of models not held out. Test: the target is a hidden
    held-out object (drawn among them). Hidden = below the detector's threshold at the start."""
    hidden = [o for o in house.objects() if o.visibility is not None and o.visibility < min_visible]
    if house.split == "train":
        house.candidate_targets = [o.id for o in hidden if o.model_id not in held_out]
        house.target = None
    else:
        cands = [o.id for o in hidden if o.model_id in held_out]
        house.candidate_targets = cands
        house.target = str(rng.choice(cands)) if cands else None
