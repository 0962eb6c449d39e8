"""The layouts stage: every train and test house sampled from the priors, sharded and resumable.
"""

from __future__ import annotations

from hms.core.config import Profile
from hms.core.paths import assets_dir
from hms.core.shards import ProgressFn, Shard, StageResult, run_shards
from hms.houses.fidelity import fidelity_counts
from hms.houses.plan import SPLITS, layout_shards, shard_ranges
from hms.houses.workers import shard_meta, worker_library, worker_profile
from hms.world.containers import load_container_models
from hms.world.priors import load_priors
from hms.world.scene_graph import write_houses


def _layout_worker(shard: Shard) -> dict:
    from hms.layout.sampling import LayoutStats, sample_house

    profile = worker_profile(shard.profile_ref)
    library = worker_library(profile)
    models = load_container_models(assets_dir() / profile.generation.containers)
    priors = load_priors(profile, shard.split, container_models=models)
    houses_range = shard_ranges(profile, shard.split)[shard.index]
    stats = LayoutStats()
    houses = [sample_house(profile, priors, models, library, shard.split, i, stats) for i in houses_range]
    write_houses(shard.output, houses, shard_meta(shard, profile, houses_range))
    return {**stats.counts, **fidelity_counts(houses, shard.split)}


def build_layouts(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Sample the storage layouts of every train and test house (sharded, resumable)."""
    library = worker_library(profile)
    for split in SPLITS:
        library.check_covers(load_priors(profile, split).categories(), f"priors ({split}) of profile {profile.name}")
    return run_shards(layout_shards(profile), _layout_worker, profile.worker_count(), progress)
