"""The dataset stage: targets assigned, one JSON per scene graph, the split's index (sharded).

Files: ``runs/<profile>/dataset/<split>/<house>.json`` and the shards that list them, and
``dataset/index.json`` (held-out models, every house's row), always rewritten from the shards.
"""

from __future__ import annotations

from collections import Counter

from hms.core.config import Profile
from hms.core.shards import ProgressFn, Shard, StageResult, run_shards
from hms.houses.plan import HOUSE_FILES, SPLITS, shard_path, shard_ranges, split_shards
from hms.houses.workers import shard_meta, worker_library, worker_profile
from hms.world.scene_graph import House, read_houses


def _split_worker(shard: Shard) -> dict:
    import numpy as np

    from hms.core.io import atomic_write_text
    from hms.dataset.targets import assign_targets
    from hms.objects.held_out import held_out_set
    from hms.world.scene_graph import dumps, to_jsonable

    profile = worker_profile(shard.profile_ref)
    library = worker_library(profile)
    held = held_out_set(library, profile)
    _, houses = read_houses(shard.inputs[0])
    stats: Counter = Counter()
    entries = []
    for h in houses:
        rng = np.random.default_rng([profile.seed, 7002, h.index, 1 if h.split == "train" else 2])
        assign_targets(h, held, rng, profile.detector.min_visible)
        path = profile.paths.stage("dataset", h.split) / f"{h.id}.json"
        atomic_write_text(path, dumps(to_jsonable(h)))
        entries.append({"house": h.id, "file": path.name, "target": h.target, "candidates": len(h.candidate_targets)})
        stats["houses"] += 1
        stats["candidate_targets"] += len(h.candidate_targets)
        stats["without_target"] += int(h.split == "test" and h.target is None)
        stats["without_candidates"] += int(not h.candidate_targets)
    from hms.world.scene_graph import dumps as _dumps

    meta = shard_meta(shard, profile, shard_ranges(profile, shard.split)[shard.index])
    atomic_write_text(shard.output, _dumps({"meta": meta, "houses": entries}, indent=None))
    from hms.core.shards import FILES

    return {**stats, FILES: [profile.paths.stage("dataset", shard.split) / e["file"] for e in entries]}


def build_split(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Held-out targets, per-house target(s), one JSON per scene graph and an index (sharded)."""
    from hms.core.io import atomic_write_text

    result = run_shards(split_shards(profile), _split_worker, profile.worker_count(), progress, prune=HOUSE_FILES)
    atomic_write_text(profile.paths.dataset_index, dataset_index(profile))  # always rewritten: derived data
    return result


def dataset_index(profile: Profile) -> str:
    """The text of ``dataset/index.json``: held-out models and every house's row, from the
    dataset shards. It is derived from them, so the check recomputes it instead of a checksum."""
    from hms.core.io import read_json
    from hms.objects.held_out import held_out_models, held_out_set
    from hms.world.scene_graph import dumps

    lib = worker_library(profile)
    index = {"profile": profile.name, "seed": profile.seed, "held_out": held_out_models(lib, profile),
             "held_out_with_variants": sorted(held_out_set(lib, profile))}
    for split in SPLITS:
        rows = []
        for i, _ in enumerate(shard_ranges(profile, split)):
            rows += read_json(shard_path(profile, "dataset", split, i))["houses"]
        index[split] = rows
    return dumps(index)


def load_dataset(profile: Profile, split: str) -> list[House]:
    """The scene graphs of a split with targets, observations and render paths."""
    from hms.core.io import read_record

    out = []
    for i, _ in enumerate(shard_ranges(profile, split)):
        files = read_record(shard_path(profile, "dataset", split, i), lambda d: [str(r["file"]) for r in d["houses"]],
                            "dataset shard")
        out += [read_record(profile.paths.stage("dataset", split) / f, House.from_dict, "house") for f in files]
    return out


def candidate_counts(profile: Profile) -> list[int]:
    """How many candidate targets each training graph has, in index order (the asset's metadata;
    run apart from ``hms run``'s process on a large profile: reading the houses leaves memory
    behind, ``pipeline.checks.run_apart``)."""
    return [len(h.candidate_targets or []) for h in load_dataset(profile, "train")]
