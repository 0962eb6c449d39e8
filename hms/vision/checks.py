"""The renders' invariants, recomputed from the layer files (the ``renders`` asset checks).

Stored observations agree with the depth layers; every object has pixels, a feasible removal
sequence and a depth inside its collision hull's.
"""

from __future__ import annotations

import numpy as np

from hms.core.config import Profile
from hms.houses.plan import check_shard_files, render_shards
from hms.houses.pool import ShelfPool, first_worst, pool_map
from hms.objects.library import ObjectLibrary
from hms.world.scene_graph import House

#: rendered depth of an object may lie this far outside the depth range of its collision hull at
#: its pose (the hull holds the visual mesh to within mesh_tools.HULL_TOLERANCE, 0.5 mm; the rest
#: is rasterisation)
DEPTH_TOLERANCE = 0.0015  # m


def _observe_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple:
    from hms.core.geometry import hull_vertices, quat_to_matrix
    from hms.objects.library import collision_file
    from hms.vision.observe import MIN_OBJECT_PIXELS

    root = profile.paths.root
    min_visible = profile.detector.min_visible
    problems: list[str] = []
    worst_depth, worst_depth_at, worst_carcass, n = 0.0, None, 1.0, 0
    for hid, s in shelves:
        if not s.render:
            problems.append(f"{hid}/{s.id}: not rendered")
            continue
        with np.load(root / s.render["layers"], allow_pickle=False) as z:
            cam, ids, windows = z["camera"], [str(i) for i in z["ids"]], z["windows"]
            obj_depth, bay_depth = z["obj_depth"], z["bay_depth"]
        eye, target = cam[3:6], cam[6:9]
        axis = (target - eye) / np.linalg.norm(target - eye)
        offsets = np.r_[0, np.cumsum(windows[:, 2].astype(np.int64) * windows[:, 3])]
        index = {k: i for i, k in enumerate(ids)}
        for o in s.objects:
            n += 1
            where = f"{hid}/{s.id}/{o.id}"
            if not o.pixels or o.pixels < MIN_OBJECT_PIXELS:
                problems.append(f"{where}: no pixels in the image ({o.pixels} when rendered alone)")
            if o.removals is None:
                problems.append(f"{where}: no feasible removal sequence")
            i = index.get(o.id)
            if i is None:
                problems.append(f"{where}: no layer")
                continue
            y0, x0, hh, ww = (int(v) for v in windows[i])
            d = obj_depth[offsets[i]:offsets[i + 1]].reshape(hh, ww)
            mask = np.isfinite(d)
            if not mask.any():
                continue
            carcass = float((bay_depth[y0:y0 + hh, x0:x0 + ww][mask] < d[mask]).mean())
            worst_carcass = min(worst_carcass, 1.0 - carcass)
            if 1.0 - carcass < min_visible:
                problems.append(f"{where}: the shelf's carcass alone hides {carcass:.0%} of it: never detectable")
            m = library.get(o.model_id)
            v = (hull_vertices(collision_file(library, m)) * o.scale) @ quat_to_matrix(
                o.pose.orientation).T + np.asarray(o.pose.position)
            hd = (v - eye) @ axis
            out = max(float(hd.min() - d[mask].min()), float(d[mask].max() - hd.max()), 0.0)
            if out > worst_depth:
                worst_depth, worst_depth_at = out, where
            if out > DEPTH_TOLERANCE:
                problems.append(f"{where}: rendered depth lies {out * 1000:.1f} mm outside its collision hull's "
                                f"depth range (the visual mesh pokes out of the hull; tolerance "
                                f"{DEPTH_TOLERANCE * 1000:g} mm)")
    return problems, worst_depth, worst_depth_at, worst_carcass, n


def check_observations(houses: list[House], library: ObjectLibrary, profile: Profile,
                       pool: ShelfPool | None = None) -> tuple[list[str], dict]:
    """Every object of every rendered shelf, from the stored observations and the depth layers
    (only their depth arrays are read: ~2 ms a shelf): it has pixels when rendered alone
    (``observe.MIN_OBJECT_PIXELS``); the shelf's carcass alone does not keep it below the
    detector's threshold (else no removal could ever make it detectable); it has a feasible
    removal sequence; its rendered depth lies within its collision hull's depth range at its pose
    (``DEPTH_TOLERANCE``: the visual mesh and the hull agree)."""
    parts = pool_map(pool, _observe_shelves, [(h.id, s) for h in houses for _, s in h.shelves()], library, profile)
    worst_depth, worst_depth_at = first_worst(parts, 1, 2)
    return [x for p in parts for x in p[0]], {
        "objects_checked": sum(p[4] for p in parts),
        "worst_depth_outside_hull_mm": round(worst_depth * 1000, 3),
        "worst_depth_at": worst_depth_at,
        "lowest_visibility_behind_carcass_alone": round(min((p[3] for p in parts), default=1.0), 4),
    }


def check_renders(houses: list[House], profile: Profile, max_shelves: int = 60) -> tuple[list[str], dict]:
    """Observations stored in the JSON agree with the layer files: visibility = visible pixels in
    the composite / pixels alone, detected iff visibility >= the threshold, boxes inside the image,
    stored removal sequences replay (each removal detectable in its turn, the object after them)."""
    from hms.vision.layers import load_shelf_layers, shelf_view

    problems: list[str] = []
    root = profile.paths.root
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
        view = None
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
            if o.removals:  # the stored sequence replays: each removed object detectable when removed
                view = view or shelf_view(profile, layers)
                gone: set[str] = set()
                for r in o.removals:
                    if r not in layers.objects or view.visibility(r, frozenset(gone)) < profile.detector.min_visible:
                        problems.append(f"{h.id}/{s.id}/{o.id}: stored removal {r} of {o.removals} is not detectable "
                                        "when its turn comes")
                        break
                    gone.add(r)
                else:
                    if view.visibility(o.id, frozenset(gone)) < profile.detector.min_visible:
                        problems.append(f"{h.id}/{s.id}/{o.id}: still hidden after its stored removals {o.removals}")
    return problems, {"shelves_checked": len(shelves), "worst_visibility_error": worst}


def check_files(profile: Profile) -> tuple[list[str], dict]:
    """Every file of the renders stage against its shards' records (``renders_files_intact``)."""
    return check_shard_files(profile, render_shards)
