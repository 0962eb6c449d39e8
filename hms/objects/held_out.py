"""Which object models the test split holds out: the same for every stage that needs it.

Layouts keep a held-out model out of training houses, placement keeps it to once per test house,
the dataset split draws targets from it; each asks :func:`held_out_set` of the library.
"""

from __future__ import annotations

import numpy as np

from hms.core.config import Profile


def held_out_models(library, profile: Profile) -> dict[str, list[str]]:
    """Per category the models that are targets only in test houses (seeded, distinct models)."""
    from hms.core.errors import ConfigError

    rng = np.random.default_rng([profile.seed, 7001])
    by_cat = {c: sorted(m.id for m in ms if m.variant_of is None) for c, ms in sorted(library.by_category().items())}
    k = profile.split.held_out_per_category
    if by_cat:
        cat, smallest = min(by_cat.items(), key=lambda kv: (len(kv[1]), kv[0]))
        if k > len(smallest) - 1:
            raise ConfigError(f"invalid profile {profile.source}: split.held_out_per_category: {k} leaves category "
                              f"{cat} without a training target: the library's smallest category has {len(smallest)} "
                              f"distinct models; set at most {len(smallest) - 1}")
    out = {}
    for cat, distinct in by_cat.items():
        out[cat] = sorted(str(x) for x in rng.choice(distinct, size=k, replace=False)) if k else []
    return out


def held_out_set(library, profile: Profile) -> set[str]:
    """Held-out models and their variants (a recoloured copy of a held-out model is held out too)."""
    held = {m for ms in held_out_models(library, profile).values() for m in ms}
    return held | {m.id for m in library.models if m.variant_of in held}
