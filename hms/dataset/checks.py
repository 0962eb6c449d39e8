"""The dataset split's invariants, checked from the files (the ``dataset_split`` asset checks).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hms.core.config import Profile
from hms.core.shards import rerun_hint
from hms.dataset.stage import dataset_index
from hms.houses.plan import check_shard_files, split_shards
from hms.world.scene_graph import House


def check_split(houses_by_split: dict[str, list[House]], held_out: set[str], min_visible: float) -> tuple[list[str], dict]:
    """Held-out models are never training targets; every target starts hidden, can be uncovered
    (a feasible removal sequence) and is unambiguous (the only object of its model and of its
    description in the house); every test house names such a held-out target."""
    problems: list[str] = []
    per_train = []
    for split, houses in houses_by_split.items():
        for h in houses:
            objs = {o.id: o for o in h.objects()}
            uses = Counter(o.model_id for o in objs.values())
            descriptions = Counter(" ".join(o.description.lower().split()) for o in objs.values())
            cands = h.candidate_targets or []
            for c in cands + ([h.target] if h.target else []):
                o = objs.get(c)
                if o is None:
                    problems.append(f"{h.id}: target {c} is not in the house")
                    continue
                if o.visibility is None or o.visibility >= min_visible:
                    problems.append(f"{h.id}: target {c} is not hidden at the start (visibility {o.visibility})")
                if o.removals is None:
                    problems.append(f"{h.id}: target {c} cannot be uncovered (no feasible removal sequence)")
                if uses[o.model_id] > 1 or descriptions[" ".join(o.description.lower().split())] > 1:
                    problems.append(f"{h.id}: target {c} ({o.model_id}, {o.description!r}) is ambiguous: its model "
                                    f"or description occurs {max(uses[o.model_id], 2)} times in the house")
            if split == "train":
                per_train.append(len(cands))
                bad = [c for c in cands if c in objs and objs[c].model_id in held_out]
                if bad:
                    problems.append(f"{h.id}: held-out objects {bad} offered as training targets")
                if h.target is not None:
                    problems.append(f"{h.id}: a training house must not name a test target")
            else:
                if h.target is None:
                    problems.append(f"{h.id}: test house without a hidden held-out target")
                elif objs[h.target].model_id not in held_out:
                    problems.append(f"{h.id}: test target {h.target} is not a held-out model")
    summary = {
        "held_out_models": len(held_out),
        "train_candidates_per_graph": {
            "min": int(min(per_train)) if per_train else 0,
            "mean": round(float(np.mean(per_train)), 2) if per_train else 0.0,
            "max": int(max(per_train)) if per_train else 0,
        },
        "test_graphs_with_target": sum(1 for h in houses_by_split.get("test", []) if h.target),
    }
    return problems, summary


def check_files(profile: Profile) -> tuple[list[str], dict]:
    """Every file of the dataset stage against its shards' records, and ``dataset/index.json``
    recomputed from the (intact) shards (``dataset_files_intact``)."""
    problems, summary = check_shard_files(profile, split_shards)
    if problems:
        return problems, summary
    path = profile.paths.dataset_index
    try:
        same = path.read_text(encoding="utf-8") == dataset_index(profile)
    except (OSError, UnicodeDecodeError):
        same = False
    summary["files"] += 1
    if not same:
        problems.append(f"{path}: {'missing' if not path.exists() else 'differs from what its shards give'}; "
                        f"{rerun_hint(profile)}")
    return problems, summary
