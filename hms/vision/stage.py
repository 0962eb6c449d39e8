"""The renders stage: every settled shelf rendered as depth layers, observed, sharded and resumable.

One shard per placements shard (``hms.houses.plan.render_shards``); a shelf's layer file and
preview are written by :func:`hms.vision.layers.render_house` and listed in the shard's record.
"""

from __future__ import annotations

from pathlib import Path

from hms.core.config import Profile
from hms.core.shards import ProgressFn, Shard, StageResult, run_shards
from hms.houses.plan import HOUSE_RENDERS, render_shards
from hms.houses.workers import per_house
from hms.vision.render import process_renderer
from hms.world.scene_graph import House


def _render_files(profile: Profile, houses: list[House]) -> list[Path]:
    """The layer and preview files the renders stage wrote for ``houses``."""
    root = profile.paths.root
    return [root / s.render[k] for h in houses for _, s in h.shelves() if s.render for k in ("layers", "preview")]


def _render_worker(shard: Shard) -> dict:
    from hms.vision.layers import render_house

    return per_house(shard, lambda h, library, profile: render_house(h, library, profile, process_renderer(profile)),
                      "render_seconds", files=_render_files)


def build_renders(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Render every shelf as depth layers; visibility, detections, occluders, crops (sharded)."""
    return run_shards(render_shards(profile), _render_worker, profile.worker_count(), progress, prune=HOUSE_RENDERS)
