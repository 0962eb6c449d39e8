"""Invariants of the generated data, checked from the files alone (used by the asset checks).

Each function returns a list of problems (empty = passed) and a summary dict for metadata.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hms.config import Profile
from hms.objects.library import ObjectLibrary
from hms.scene_graph import House


def check_library(library: ObjectLibrary, categories: set[str], min_per_category: int = 1,
                  min_models: int = 1) -> tuple[list[str], dict]:
    """Every category has ``min_per_category`` distinct models (variants do not count), the library
    ``min_models`` in all; every model has files, a stable pose and loads in pybullet."""
    from hms.physics import bullet_client

    problems = []
    by_cat = library.by_category()
    for c in sorted(categories):
        n = len([m for m in by_cat.get(c, []) if m.variant_of is None])
        if n < min_per_category:
            problems.append(f"category {c}: {n} distinct models, need {min_per_category}")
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
            col = client.createCollisionShape(p.GEOM_MESH, fileName=str(library.path(m.collision_mesh)))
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


def check_layouts(houses: list[House], profile: Profile, split: str) -> tuple[list[str], dict]:
    g = profile.generation
    problems = []
    expected = g.train_graphs if split == "train" else g.test_graphs
    if len(houses) != expected:
        problems.append(f"{split}: {len(houses)} houses, profile asks for {expected}")
    per_shelf = []
    for h in houses:
        models = Counter(o.model_id for o in h.objects())
        ids = Counter(o.id for o in h.objects())
        for mid, n in models.items():
            if n > 1:
                problems.append(f"{h.id}: model {mid} occurs {n} times")
        for oid, n in ids.items():
            if n > 1:
                problems.append(f"{h.id}: object id {oid} occurs {n} times")
        if not h.rooms:
            problems.append(f"{h.id}: no rooms")
        for r in h.rooms:
            if not r.containers:
                problems.append(f"{h.id}/{r.id}: room without containers")
            for c in r.containers:
                if not c.shelves:
                    problems.append(f"{h.id}/{c.id}: container without shelves")
                for s in c.shelves:
                    n = len(s.objects)
                    per_shelf.append(n)
                    cats = {cat for _, cat in s.categories}
                    if not 1 <= len(cats) <= 2:
                        problems.append(f"{h.id}/{s.id}: {len(cats)} categories")
                    if not g.objects_per_shelf[0] <= n <= g.objects_per_shelf[1]:
                        problems.append(f"{h.id}/{s.id}: {n} objects, outside {list(g.objects_per_shelf)}")
                    for o in s.objects:
                        if o.category not in cats:
                            problems.append(f"{h.id}/{s.id}/{o.id}: category {o.category} not on this shelf")
    counts = [h.counts() for h in houses]
    summary = {
        "houses": len(houses),
        "mean_per_house": {k: round(float(np.mean([c[k] for c in counts])), 2) for k in counts[0]} if counts else {},
        "objects_per_shelf": [int(min(per_shelf)), int(max(per_shelf))] if per_shelf else [],
    }
    return problems, summary


def check_placements(
    houses: list[House], library: ObjectLibrary, profile: Profile, max_shelves: int | None = None
) -> tuple[list[str], dict]:
    """Rebuild shelves from the stored poses and check them in pybullet.

    Every object: has a pose, lies inside its shelf, penetrates nothing deeper than
    ``max_penetration`` and stays put when rebuilt from them (``hms.physics.rebuild_test``).
    """
    from hms.physics import REST_TEST_MOTION, REST_TEST_STEPS, ShelfWorld, rebuild_test
    from hms.placement import shelf_geometry

    cfg = profile.physics
    problems: list[str] = []
    shelves = [(h, s) for h in houses for _, s in h.shelves()]
    if max_shelves is not None and len(shelves) > max_shelves:
        step = len(shelves) / max_shelves
        shelves = [shelves[int(i * step)] for i in range(max_shelves)]
    world = ShelfWorld()
    worst_pen = worst_move = 0.0
    try:
        for h, s in shelves:
            geom = shelf_geometry(s)
            objs = []
            for o in s.objects:
                if o.pose is None:
                    problems.append(f"{h.id}/{s.id}/{o.id}: no pose")
                    continue
                pos = o.pose.position
                if not (abs(pos[0]) <= geom.width / 2 and abs(pos[1]) <= geom.depth / 2 and 0 < pos[2] < geom.clearance):
                    problems.append(f"{h.id}/{s.id}/{o.id}: outside its shelf")
                objs.append((o.id, library.get(o.model_id), o.scale, pos, o.pose.orientation))
            for r in rebuild_test(world, geom, library, cfg, objs):
                worst_pen, worst_move = max(worst_pen, r.penetration), max(worst_move, r.moved)
                if r.penetration > cfg.max_penetration:
                    problems.append(f"{h.id}/{s.id}/{r.key}: penetrates {r.penetration * 1000:.2f} mm")
                if r.moved > REST_TEST_MOTION:
                    problems.append(f"{h.id}/{s.id}/{r.key}: not at rest (moved {r.moved * 1000:.1f} mm in {REST_TEST_STEPS} steps)")
    finally:
        world.close()
    summary = {
        "shelves_checked": len(shelves),
        "objects_checked": sum(len(s.objects) for _, s in shelves),
        "worst_penetration_mm": round(worst_pen * 1000, 3),
        "worst_rest_motion_mm": round(worst_move * 1000, 3),
    }
    return problems, summary


def check_renders(houses: list[House], profile: Profile, max_shelves: int = 60) -> tuple[list[str], dict]:
    """Observations stored in the JSON agree with the layer files: visibility = visible pixels in
    the composite / pixels alone, detected iff visibility >= the threshold, boxes inside the image."""
    from hms.dataset import load_shelf_layers
    from hms.paths import profile_dir

    problems: list[str] = []
    root = profile_dir(profile.name)
    shelves = [(h, s) for h in houses for _, s in h.shelves()]
    if len(shelves) > max_shelves:
        step = len(shelves) / max_shelves
        shelves = [shelves[int(i * step)] for i in range(max_shelves)]
    worst = 0.0
    for h, s in shelves:
        if not s.render:
            problems.append(f"{h.id}/{s.id}: not rendered")
            continue
        layers, crops = load_shelf_layers(root / s.render["layers"])
        _, _, index = layers.composite()
        order = list(layers.objects)
        for o in s.objects:
            if o.id not in layers.objects:
                problems.append(f"{h.id}/{s.id}/{o.id}: no layer")
                continue
            k = order.index(o.id)
            alone = layers.objects[o.id].pixels
            vis = float((index == k).sum()) / alone if alone else 0.0
            worst = max(worst, abs(vis - (o.visibility or 0.0)))
            if abs(vis - (o.visibility or 0.0)) > 1e-6:
                problems.append(f"{h.id}/{s.id}/{o.id}: stored visibility {o.visibility} != {vis:.6f} from the masks")
            if o.detected != (vis >= profile.detector.min_visible):
                problems.append(f"{h.id}/{s.id}/{o.id}: detected={o.detected} disagrees with visibility {vis:.3f}")
            if o.detected and (o.id not in crops):
                problems.append(f"{h.id}/{s.id}/{o.id}: detected but no crop")
            if o.bbox is not None and not all(0.0 <= v <= 1.0 for v in o.bbox):
                problems.append(f"{h.id}/{s.id}/{o.id}: bbox {o.bbox} outside the image")
    return problems, {"shelves_checked": len(shelves), "worst_visibility_error": worst}


def check_split(houses_by_split: dict[str, list[House]], held_out: set[str], min_visible: float) -> tuple[list[str], dict]:
    """Held-out models are never training targets; every target starts hidden; every test house
    names a hidden held-out target."""
    problems: list[str] = []
    per_train = []
    for split, houses in houses_by_split.items():
        for h in houses:
            objs = {o.id: o for o in h.objects()}
            cands = h.candidate_targets or []
            for c in cands + ([h.target] if h.target else []):
                o = objs.get(c)
                if o is None:
                    problems.append(f"{h.id}: target {c} is not in the house")
                elif o.visibility is None or o.visibility >= min_visible:
                    problems.append(f"{h.id}: target {c} is not hidden at the start (visibility {o.visibility})")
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
