"""Counts of what the houses hold, summed over shards, for the priors tests in the metadata.

Workers count houses, shelves, objects and each container's room per prior as they write a
shard (``fidelity_counts``); the asset sums them (``fidelity_of_stats``) instead of reading every
house again.
"""

from __future__ import annotations

from collections import Counter

from hms.core.config import Profile
from hms.houses.plan import SPLITS, n_graphs
from hms.world.scene_graph import House


def container_rooms(houses: list[House]) -> dict[str, Counter]:
    """Per container prior, how many of its containers stand in each room label, over ``houses``
    (what :func:`prior_fidelity` tests)."""
    out: dict[str, Counter] = {}
    for h in houses:
        for r in h.rooms:
            for c in r.containers:
                out.setdefault(c.prior, Counter())[r.label] += 1
    return out


#: shard stats under this prefix count what the priors tests need (see fidelity_counts)
FIDELITY = "fidelity/"


def fidelity_counts(houses: list[House], split: str) -> dict[str, int]:
    """What a stage's fidelity metadata needs of a shard's houses, as numbers that sum over shards:
    houses, shelves and objects, and per container prior its containers per room label
    (``hms.houses.fidelity.container_rooms``). ``fidelity_of_stats`` reads them back."""
    out = {f"{FIDELITY}{split}/houses": len(houses),
           f"{FIDELITY}{split}/shelves": sum(1 for h in houses for _ in h.shelves()),
           f"{FIDELITY}{split}/objects": sum(len(s.objects) for h in houses for _, s in h.shelves())}
    for prior, rooms in container_rooms(houses).items():
        for label, k in rooms.items():
            out[f"{FIDELITY}{split}/rooms/{prior}/{label}"] = k
    return out


def fidelity_of_stats(profile: Profile, stats: dict) -> dict | None:
    """Per split (houses, shelves, objects, container rooms) from a stage's summed shard stats
    (``fidelity_counts``), or None when they do not cover every house (shards written before
    these counts existed): then the houses must be read."""
    out = {}
    for split in SPLITS:
        n = stats.get(f"{FIDELITY}{split}/houses")
        if n != n_graphs(profile, split):
            return None
        out[split] = {"houses": int(n), "shelves": int(stats.get(f"{FIDELITY}{split}/shelves", 0)),
                      "objects": int(stats.get(f"{FIDELITY}{split}/objects", 0)), "rooms": {}}
    for key, k in stats.items():
        parts = key.split("/")
        if key.startswith(FIDELITY) and len(parts) > 2 and parts[2] == "rooms":
            if len(parts) != 5 or parts[1] not in out:
                return None  # a name with a slash in it: read the houses
            out[parts[1]]["rooms"].setdefault(parts[3], Counter())[parts[4]] += int(k)
    return out
