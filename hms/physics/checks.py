"""The placements' invariants, recomputed from the stored poses (the ``object_placements`` asset checks).

Every shelf is rebuilt in pybullet from its file: within tolerance, at rest over a full second,
carried by the board or the objects below it. The per-shelf work runs in a
:class:`hms.houses.pool.ShelfPool` when the caller passes one.
"""

from __future__ import annotations

from collections import Counter

from hms.core.config import Profile
from hms.houses.plan import check_shard_files, placement_shards
from hms.houses.pool import ShelfPool, first_worst, pool_map, sample_shelves, stored_objects
from hms.objects.library import ObjectLibrary
from hms.world.scene_graph import House


def _rebuild_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple[list[str], float, float]:
    from hms.physics.world import REST_TEST_MOTION, REST_TEST_STEPS, ShelfWorld, rebuild_test
    from hms.world.containers import shelf_geometry

    cfg = profile.physics
    problems: list[str] = []
    worst_pen = worst_move = 0.0
    world = ShelfWorld()
    try:
        for hid, s in shelves:
            geom = shelf_geometry(s)
            objs = []
            for o in s.objects:
                if o.pose is None:
                    problems.append(f"{hid}/{s.id}/{o.id}: no pose")
                    continue
                pos = o.pose.position
                if not (abs(pos[0]) <= geom.width / 2 and abs(pos[1]) <= geom.depth / 2 and 0 < pos[2] < geom.clearance):
                    problems.append(f"{hid}/{s.id}/{o.id}: outside its shelf")
                objs.append((o.id, library.get(o.model_id), o.scale, pos, o.pose.orientation))
            for r in rebuild_test(world, geom, library, cfg, objs):
                worst_pen, worst_move = max(worst_pen, r.penetration), max(worst_move, r.moved)
                if r.penetration > cfg.max_penetration:
                    problems.append(f"{hid}/{s.id}/{r.key}: penetrates {r.penetration * 1000:.2f} mm")
                if r.moved > REST_TEST_MOTION:
                    problems.append(f"{hid}/{s.id}/{r.key}: not at rest (moved {r.moved * 1000:.1f} mm in {REST_TEST_STEPS} steps)")
    finally:
        world.close()
    return problems, worst_pen, worst_move


def check_placements(
    houses: list[House], library: ObjectLibrary, profile: Profile, max_shelves: int | None = None,
    pool: ShelfPool | None = None,
) -> tuple[list[str], dict]:
    """Rebuild shelves from the stored poses and check them in pybullet.

    Every object: has a pose, lies inside its shelf, penetrates nothing deeper than
    ``max_penetration`` and stays put when rebuilt from them (``hms.physics.world.rebuild_test``).
    ``max_shelves``: a sample spread over the houses; ``pool``: processes to share the shelves.
    """
    shelves = sample_shelves([(h.id, s) for h in houses for _, s in h.shelves()], max_shelves)
    parts = pool_map(pool, _rebuild_shelves, shelves, library, profile)
    summary = {
        "shelves_checked": len(shelves),
        "objects_checked": sum(len(s.objects) for _, s in shelves),
        "worst_penetration_mm": round(max((p[1] for p in parts), default=0.0) * 1000, 3),
        "worst_rest_motion_mm": round(max((p[2] for p in parts), default=0.0) * 1000, 3),
    }
    return [x for p in parts for x in p[0]], summary


def _rest_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple[list[str], float, str | None, float]:
    import math

    from hms.physics.world import AT_REST_MOTION, AT_REST_SECONDS, AT_REST_TILT, ShelfWorld, rest_test
    from hms.world.containers import shelf_geometry

    problems: list[str] = []
    worst_move, worst_tilt, worst_at = 0.0, 0.0, None
    world = ShelfWorld()
    try:
        for hid, s in shelves:
            for r in rest_test(world, shelf_geometry(s), library, profile.physics, stored_objects(library, s)):
                if r.moved > worst_move:
                    worst_move, worst_at = r.moved, f"{hid}/{s.id}/{r.key}"
                worst_tilt = max(worst_tilt, r.tilt)
                if r.moved > AT_REST_MOTION or r.tilt > AT_REST_TILT:
                    problems.append(f"{hid}/{s.id}/{r.key}: not at rest: moved {r.moved * 1000:.1f} mm and turned "
                                    f"{math.degrees(r.tilt):.1f} deg in {AT_REST_SECONDS:g} s after loading "
                                    f"(limits {AT_REST_MOTION * 1000:g} mm, {math.degrees(AT_REST_TILT):g} deg)")
    finally:
        world.close()
    return problems, worst_move, worst_at, worst_tilt


def check_at_rest(houses: list[House], library: ObjectLibrary, profile: Profile,
                  max_shelves: int | None = None, pool: ShelfPool | None = None) -> tuple[list[str], dict]:
    """Every object stays at rest for ``AT_REST_SECONDS`` of simulation after its shelf is rebuilt
    from the stored poses (``hms.physics.world.rest_test``, the settling world's contact settings): it
    gets no farther than ``AT_REST_MOTION`` from its stored position nor turns more than
    ``AT_REST_TILT`` from its stored orientation. ``max_shelves``: a sample spread over the houses.
    ~50 ms a shelf."""
    import math

    from hms.physics.world import AT_REST_SECONDS

    shelves = sample_shelves([(h.id, s) for h in houses for _, s in h.shelves()], max_shelves)
    parts = pool_map(pool, _rest_shelves, shelves, library, profile)
    worst_move, worst_at = first_worst(parts, 1, 2)
    return [x for p in parts for x in p[0]], {
        "shelves_checked": len(shelves),
        "objects_checked": sum(len(s.objects) for _, s in shelves),
        "seconds_simulated": AT_REST_SECONDS,
        "worst_motion_mm": round(worst_move * 1000, 3),
        "worst_motion_at": worst_at,
        "worst_turn_deg": round(math.degrees(max((p[3] for p in parts), default=0.0)), 3),
    }


def _support_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple[list[str], Counter, int]:
    from hms.physics.supports import posed_hulls, supports

    max_pile = profile.generation.max_pile
    problems: list[str] = []
    levels: Counter = Counter()
    n = 0
    for hid, s in shelves:
        for k, sp in supports(posed_hulls(library, stored_objects(library, s))).items():
            n += 1
            levels[sp.level] += 1
            where = f"{hid}/{s.id}/{k}"
            if sp.level is None:
                problems.append(f"{where}: nothing carries it (its lowest point {sp.bottom * 1000:.1f} mm above "
                                "the board touches nothing below it)")
            elif not sp.balanced:
                problems.append(f"{where}: not balanced: the weight of it and its load lies outside its contacts "
                                f"with {', '.join(sp.supporters) or 'the board'}")
            elif sp.level > max_pile:
                problems.append(f"{where}: in a pile {sp.level} high (on {', '.join(sp.supporters)}), "
                                f"generation.max_pile is {max_pile}")
    return problems, levels, n


def check_supports(houses: list[House], library: ObjectLibrary, profile: Profile,
                   pool: ShelfPool | None = None) -> tuple[list[str], dict]:
    """Every object of every shelf is carried, from the hulls at the stored poses alone
    (``hms.physics.supports``): its lowest point on the board or it touches objects below it,
    the weight of it and of what rests on it over those contacts, and no pile higher than
    ``generation.max_pile``. ~1 ms a shelf."""
    parts = pool_map(pool, _support_shelves, [(h.id, s) for h in houses for _, s in h.shelves()], library, profile)
    levels: Counter = Counter()
    for p in parts:
        levels.update(p[1])
    return [x for p in parts for x in p[0]], {
        "objects_checked": sum(p[2] for p in parts),
        "pile_levels": {str(k): v for k, v in sorted(levels.items(), key=str)},
        "max_pile": profile.generation.max_pile}


def check_files(profile: Profile) -> tuple[list[str], dict]:
    """Every file of the placements stage against its shards' records (``placements_files_intact``)."""
    return check_shard_files(profile, placement_shards)
