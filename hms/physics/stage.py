"""The placements stage: every shelf of every house settled with pybullet, sharded and resumable.

One shard per layouts shard (``hms.houses.plan.placement_shards``). A test house whose held-out
model chance left visible or absent gets one hidden on a shelf (``hms.physics.planting``), which
renders the shelf to see it: this stage needs the renderer as well as physics.
"""

from __future__ import annotations

from hms.core.config import Profile
from hms.core.shards import ProgressFn, Shard, StageResult, run_shards
from hms.houses.fidelity import fidelity_counts
from hms.houses.plan import placement_shards
from hms.houses.workers import per_house
from hms.vision.render import process_renderer

_WORLD = None


def _placement_worker(shard: Shard) -> dict:
    from hms.physics.placement import place_house
    from hms.physics.world import ShelfWorld

    global _WORLD
    if _WORLD is None:
        import atexit

        _WORLD = ShelfWorld()
        atexit.register(_WORLD.close)
    def settle_house(h, library, profile):
        stats = place_house(h, library, profile, _WORLD)
        if h.split == "test":
            from hms.physics.planting import ensure_hidden_held_out

            stats.update(ensure_hidden_held_out(h, library, profile, _WORLD, process_renderer(profile)))
        return stats

    return per_house(shard, settle_house, "settle_seconds", counts=fidelity_counts)


def build_placements(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Place and settle the objects of every shelf with pybullet (sharded, resumable)."""
    return run_shards(placement_shards(profile), _placement_worker, profile.worker_count(), progress)
