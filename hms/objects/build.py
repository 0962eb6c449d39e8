"""Build the object library of a profile from its configured source."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from hms.config import ConfigError, Profile
from hms.io import atomic_write_text, read_json
from hms.objects.library import ObjectLibrary, ObjectModel
from hms.shards import Shard, run_shards
from hms.paths import profile_dir
from hms.priors import load_categories


def library_dir(profile: Profile) -> Path:
    return profile_dir(profile.name) / "objects"


def build_library(profile: Profile, progress: Callable[[int, int], None] | None = None) -> ObjectLibrary:
    """Write the library under ``runs/<profile>/objects/``; reuse it when its inputs are unchanged."""
    root = library_dir(profile)
    digest = profile.digest("objects", "seed")
    stamp = root / "library.digest"
    if stamp.exists() and stamp.read_text() == digest and (root / ObjectLibrary.FILE).exists():
        return ObjectLibrary.load(root)
    categories = load_categories()
    if profile.objects.source == "procedural":
        shards = [
            Shard("objects", cat, 0, root / "procedural" / f"{cat}.json", (), profile.digest("objects", "seed"), profile.source)
            for cat in sorted(categories)
        ]
        run_shards(shards, _procedural_worker, profile.worker_count(), (lambda d, t, m: progress(d, t)) if progress else None)
        models = [ObjectModel.from_dict(m) for s in shards for m in read_json(s.output)["models"]]
        lib = ObjectLibrary(root=root, models=models)
    else:
        raise ConfigError(
            f"profile {profile.name}: objects.source {profile.objects.source!r} is not available yet "
            "(the real-mesh catalogue is built in a later stage); use 'procedural'"
        )
    lib.save()
    atomic_write_text(stamp, digest)
    return lib


def _procedural_worker(shard: Shard) -> dict:
    """One category's procedural models (a shard of the library build)."""
    from dataclasses import asdict

    from hms.config import load_profile
    from hms.objects.procedural import generate_model
    from hms.scene_graph import dumps

    profile = load_profile(shard.profile_ref)
    root = library_dir(profile)
    label = load_categories()[shard.split]
    models = [generate_model(shard.split, i, profile.seed, root, label) for i in range(profile.objects.variants_per_category)]
    meta = {"stage": "objects", "category": shard.split, "input_digest": shard.input_digest()}
    atomic_write_text(shard.output, dumps({"meta": meta, "models": [asdict(m) for m in models]}))
    return {"models": len(models)}


def load_library(profile: Profile) -> ObjectLibrary:
    root = library_dir(profile)
    if not (root / ObjectLibrary.FILE).exists():
        raise FileNotFoundError(
            f"no object library at {root}: materialise the object_library asset first "
            f"(hms run --profile {profile.name} --select object_library)"
        )
    return ObjectLibrary.load(root)
