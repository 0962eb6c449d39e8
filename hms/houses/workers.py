"""What every house stage's worker does: load the profile and library once, edit houses, write the shard.

``worker_profile`` and ``worker_library`` are cached per process (a worker runs many shards);
``per_house`` is the body of a house-by-house stage (placements, renders): read the upstream
shard, run a function on each house, write the shard with its meta (``shard_meta``) and stats.
"""

from __future__ import annotations

import time
from collections import Counter
from functools import lru_cache
from pathlib import Path

from hms.core.config import Profile, read_profile
from hms.core.shards import Shard
from hms.houses.plan import shard_ranges
from hms.objects.library import ObjectLibrary
from hms.objects.stage import load_library
from hms.world.scene_graph import read_houses, write_houses


def worker_profile(ref: str) -> Profile:
    path = Path(ref)
    return _load_profile_at(ref, path.stat().st_mtime_ns if path.exists() else 0)


@lru_cache(maxsize=8)
def _load_profile_at(ref: str, mtime: int) -> Profile:
    return read_profile(ref)


@lru_cache(maxsize=4)
def _cached_library(root: str, mtime: float) -> ObjectLibrary:
    return ObjectLibrary.load(Path(root))


def worker_library(profile: Profile) -> ObjectLibrary:
    root = profile.paths.objects
    path = root / ObjectLibrary.FILE
    if not path.exists():
        load_library(profile)  # raises the helpful error
    return _cached_library(str(root), path.stat().st_mtime)


def per_house(shard: Shard, fn, seconds_key: str, files=None, counts=None) -> dict:
    """The body of a house-by-house worker: read the upstream shard, run ``fn(house, library,
    profile)`` on every house (it edits the house and returns counts), write the shard.
    ``files(profile, houses)``: the other files ``fn`` wrote (for the shard's record);
    ``counts(houses, split)``: more stats of the houses as written."""
    from hms.core.shards import FILES

    profile = worker_profile(shard.profile_ref)
    library = worker_library(profile)
    _, houses = read_houses(shard.inputs[0])
    t0 = time.perf_counter()
    stats: Counter = Counter()
    for h in houses:
        stats.update(fn(h, library, profile))
    stats[seconds_key] = time.perf_counter() - t0
    write_houses(shard.output, houses, shard_meta(shard, profile, shard_ranges(profile, shard.split)[shard.index]))
    out = dict(stats)
    if counts is not None:
        out.update(counts(houses, shard.split))
    if files is not None:
        out[FILES] = files(profile, houses)
    return out


def shard_meta(shard: Shard, profile: Profile, houses: range) -> dict:
    return {
        "stage": shard.stage,
        "split": shard.split,
        "shard": shard.index,
        "houses": [houses.start, houses.stop],
        "profile": profile.name,
        "seed": profile.seed,
        "input_digest": shard.input_digest(),
    }
