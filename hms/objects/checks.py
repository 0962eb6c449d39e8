"""The object library's invariants, checked from its files (the ``object_library`` asset checks).
"""

from __future__ import annotations

from hms.core.config import Profile
from hms.core.shards import rerun_hint
from hms.objects.library import ObjectLibrary
from hms.objects.stage import library_file_problems


def check_library(library: ObjectLibrary, categories: set[str], min_per_category: int = 1,
                  min_models: int = 1) -> tuple[list[str], dict]:
    """Every category has ``min_per_category`` distinct models (variants do not count), the library
    ``min_models`` in all; every model has its own description (the search target is named by it
    alone), files, a stable pose and loads in pybullet."""
    from hms.core.bullet import bullet_client

    problems = []
    by_cat = library.by_category()
    for c in sorted(categories):
        n = len([m for m in by_cat.get(c, []) if m.variant_of is None])
        if n < min_per_category:
            problems.append(f"category {c}: {n} distinct models, need {min_per_category}")
    from hms.objects.library import duplicate_descriptions

    for text, ids in duplicate_descriptions(library.models).items():
        problems.append(f"description {text!r} names {len(ids)} models ({', '.join(ids)}): a target's description "
                        "must name one object; give each its own (assets/objects/catalogue.csv)")
    for m in library.models:
        if not m.description.strip():
            problems.append(f"{m.id}: no description")
    p, client = bullet_client()
    if len(library) < min_models:
        problems.append(f"{len(library)} models in the library, need {min_models}")
    try:
        for m in library.models:
            for rel in (m.visual_mesh, m.collision_mesh) + ((m.texture,) if m.texture else ()):
                if not library.path(rel).exists():
                    problems.append(f"{m.id}: missing file {rel}")
            if not m.stable_poses or abs(sum(s.probability for s in m.stable_poses) - 1.0) > 1e-3:
                problems.append(f"{m.id}: stable pose probabilities do not sum to 1")
            try:  # pybullet raises on a file it cannot read (it never returns -1 here)
                col = client.createCollisionShape(p.GEOM_MESH, fileName=str(library.path(m.collision_mesh)))
            except p.error:
                col = -1
            if col < 0:
                problems.append(f"{m.id}: pybullet cannot load its collision mesh")
    finally:
        p.disconnect(physicsClientId=client._client)
        client._client = -1
    summary = {
        "models": len(library),
        "distinct": sum(1 for m in library.models if m.variant_of is None),
        "procedural": sum(1 for m in library.models if m.procedural),
        "categories": len(by_cat),
        "per_category": {c: len(v) for c, v in sorted(by_cat.items())},
        "skipped": library.skipped,
    }
    return problems, summary


def check_files(profile: Profile) -> tuple[list[str], dict]:
    """Every file of the object library against its records (``objects_files_intact``)."""
    problems = library_file_problems(profile, hint=rerun_hint(profile))
    return problems, {"problems": len(problems)}
