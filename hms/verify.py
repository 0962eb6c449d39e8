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
    ``min_models`` in all; every model has its own description (the search target is named by it
    alone), files, a stable pose and loads in pybullet."""
    from hms.physics import bullet_client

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


#: a container's presence rate or room choice fails the layout check when the priors would
#: give data this far off with at most this probability (far beyond chance; the 95% intervals
#: are reported beside it, and about 1 in 20 containers falls outside its 95% interval by chance)
PRIOR_P_VALUE = 1e-3
#: objects per shelf in the paper's houses (about 118 objects over 14.7 shelves)
PAPER_OBJECTS_PER_SHELF = round(118 / 14.7, 2)


def container_rooms(houses: list[House]) -> dict[str, Counter]:
    """Per container prior, how many of its containers stand in each room label, over ``houses``
    (what :func:`prior_fidelity` tests)."""
    out: dict[str, Counter] = {}
    for h in houses:
        for r in h.rooms:
            for c in r.containers:
                out.setdefault(c.prior, Counter())[r.label] += 1
    return out


def prior_fidelity(houses: list[House], priors) -> dict:
    """How far the houses' containers follow their priors: per container the presence rate
    against 1 - absent_prob (exact binomial test, Clopper-Pearson 95% interval) and the rooms it
    stands in against its room probabilities (chi-square goodness of fit; exact multinomial
    would be needed below ~5 expected per room, so rooms with expected counts < 5 are pooled)."""
    return prior_fidelity_of(len(houses), container_rooms(houses), priors)


def prior_fidelity_of(n: int, rooms_by_prior: dict[str, Counter], priors) -> dict:
    """:func:`prior_fidelity` from the counts alone: ``n`` houses and, per container prior, its
    containers per room label (:func:`container_rooms`, summed over shards)."""
    from scipy.stats import binomtest, chisquare

    out = {}
    for cp in priors.containers:
        rooms = Counter(rooms_by_prior.get(cp.name, {}))
        k, p = sum(rooms.values()), 1.0 - cp.absent_prob
        row = {"houses": n, "present": k, "rate": round(k / n, 4) if n else None, "prior": round(p, 4)}
        if n:
            iv = binomtest(k, n).proportion_ci(0.95)  # Clopper-Pearson, of the observed rate
            if p in (0.0, 1.0):  # always or never: exact
                pv = 1.0 if k == round(p * n) else 0.0
            else:
                pv = float(binomtest(k, n, p).pvalue)
            row.update({"ci95": [round(iv.low, 4), round(iv.high, 4)], "within_ci95": bool(iv.low <= p <= iv.high),
                        "p_value": round(pv, 6)})
        if k:
            names = [r for r, _ in cp.rooms]
            obs = [rooms[r] for r in names]
            exp = [pr * k for _, pr in cp.rooms]
            extra = len(set(rooms) - set(names))  # a room the priors never name: always a failure
            # pool the rooms expected < 5 times into one cell
            big = [i for i, e in enumerate(exp) if e >= 5]
            small = [i for i in range(len(exp)) if i not in big]
            o2 = [obs[i] for i in big] + ([sum(obs[i] for i in small)] if small else [])
            e2 = [exp[i] for i in big] + ([sum(exp[i] for i in small)] if small else [])
            chi = None
            if len(o2) >= 2 and min(e2) > 0:
                res = chisquare(o2, e2)
                chi = {"statistic": round(float(res.statistic), 3), "dof": len(o2) - 1, "p_value": round(float(res.pvalue), 6)}
            row["rooms"] = {r: o for r, o in zip(names, obs)}
            row["rooms_chi2"] = chi
            row["rooms_unknown"] = extra
        out[cp.name] = row
    return out


def fidelity_markdown(fidelity_by_split: dict[str, dict]) -> str:
    """Markdown table of :func:`prior_fidelity` for both splits (asset metadata, docs/DATA.md)."""
    rows = ["| split | container | present | rate | prior | 95% interval | binomial p | rooms chi-square p |",
            "| --- | --- | ---: | ---: | ---: | --- | ---: | ---: |"]
    for split, fid in fidelity_by_split.items():
        for name, v in sorted(fid.items()):
            ci = v.get("ci95")
            chi = v.get("rooms_chi2")
            flag = "" if v.get("within_ci95", True) else " (outside)"
            rows.append(f"| {split} | {name} | {v['present']}/{v['houses']} | {v['rate']:.3f} | {v['prior']:.2f} | "
                        f"{'' if ci is None else f'{ci[0]:.3f}-{ci[1]:.3f}'}{flag} | {v.get('p_value', 1.0):.3g} | "
                        f"{'n/a' if not chi else format(chi['p_value'], '.3g')} |")
    return "\n".join(rows)


def check_layouts(houses: list[House], profile: Profile, split: str, priors=None,
                  held_out: set[str] | None = None) -> tuple[list[str], dict]:
    """House counts; 1-2 categories and the configured number of objects per shelf, only of the
    shelf's categories; no model twice on one shelf; a held-out model at most once in a test
    house; no empty container or room; with ``priors``: container presence and rooms as the
    priors say (see :func:`prior_fidelity` and ``PRIOR_P_VALUE``)."""
    g = profile.generation
    problems = []
    expected = g.train_graphs if split == "train" else g.test_graphs
    if len(houses) != expected:
        problems.append(f"{split}: {len(houses)} houses, profile asks for {expected}")
    per_shelf = []
    repeated = 0
    for h in houses:
        ids = Counter(o.id for o in h.objects())
        for oid, n in ids.items():
            if n > 1:
                problems.append(f"{h.id}: object id {oid} occurs {n} times")
        models = Counter(o.model_id for o in h.objects())
        repeated += sum(1 for n in models.values() if n > 1)
        if split == "test" and held_out:
            for mid, n in models.items():
                if n > 1 and mid in held_out:
                    problems.append(f"{h.id}: held-out model {mid} occurs {n} times (a test target must be unambiguous)")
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
                    for mid, k in Counter(o.model_id for o in s.objects).items():
                        if k > 1:
                            problems.append(f"{h.id}/{s.id}: model {mid} occurs {k} times on one shelf")
                    for o in s.objects:
                        if o.category not in cats:
                            problems.append(f"{h.id}/{s.id}/{o.id}: category {o.category} not on this shelf")
    counts = [h.counts() for h in houses]
    summary = {
        "houses": len(houses),
        "mean_per_house": {k: round(float(np.mean([c[k] for c in counts])), 2) for k in counts[0]} if counts else {},
        "objects_per_shelf": {
            "min": int(min(per_shelf)), "mean": round(float(np.mean(per_shelf)), 2), "max": int(max(per_shelf)),
            "paper_mean": PAPER_OBJECTS_PER_SHELF,
            "histogram": {str(k): v for k, v in sorted(Counter(per_shelf).items())},
        } if per_shelf else {},
        "models_repeated_in_a_house": repeated,
    }
    if priors is not None and houses:
        fid = prior_fidelity(houses, priors)
        summary["priors"] = fid
        summary["containers_outside_ci95"] = sorted(k for k, v in fid.items() if not v.get("within_ci95", True))
        for name, v in fid.items():
            if v.get("p_value", 1.0) < PRIOR_P_VALUE:
                problems.append(f"{split}: container {name} present in {v['present']}/{v['houses']} houses, "
                                f"prior {v['prior']} (binomial p = {v['p_value']:.2g})")
            chi = v.get("rooms_chi2")
            if chi and chi["p_value"] < PRIOR_P_VALUE:
                problems.append(f"{split}: container {name} in rooms {v['rooms']}, priors "
                                f"{dict(next(cp.rooms for cp in priors.containers if cp.name == name))} "
                                f"(chi-square p = {chi['p_value']:.2g})")
            if v.get("rooms_unknown"):
                problems.append(f"{split}: container {name} stands in a room its priors never name")
    return problems, summary


# --- the per-shelf checks, shared out over processes ------------------------------------------

#: chunks per process, so that processes finish together
CHUNKS_PER_WORKER = 4

_POOL_SHARED: dict = {}


def _pool_init(library: ObjectLibrary, profile: Profile) -> None:
    _POOL_SHARED.update(library=library, profile=profile)


def _pool_ready() -> None:
    """A no-op task: submitted once per process to start them all at once."""


def _pool_call(fn, chunk):
    return fn(chunk, _POOL_SHARED["library"], _POOL_SHARED["profile"])


class ShelfPool:
    """Spawned processes that do the per-shelf work of the checks (``check_placements``,
    ``check_supports``, ``check_at_rest``, ``check_observations``) for one library and profile,
    started at once (they start while the caller reads the houses) and shared by every check it is
    passed to. ``map`` gives exactly what one process would, in the same order: the shelves are
    cut into contiguous chunks and the chunks' results are merged in order. With ``workers`` <= 1
    everything runs in this process."""

    def __init__(self, workers: int, library: ObjectLibrary, profile: Profile) -> None:
        self.workers, self.library, self.profile = workers, library, profile
        self._executor = None
        if workers > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self._executor = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                                 initializer=_pool_init, initargs=(library, profile))
            for _ in range(workers):  # spawns every process now (they are started on demand)
                self._executor.submit(_pool_ready)

    def map(self, fn, items: list) -> list:
        """``fn(chunk, library, profile)`` over contiguous chunks of ``items``: the list of results, in order."""
        if self._executor is None or len(items) < 2:
            return [fn(items, self.library, self.profile)]
        n = min(len(items), self.workers * CHUNKS_PER_WORKER)
        bounds = [round(i * len(items) / n) for i in range(n + 1)]
        chunks = [items[a:b] for a, b in zip(bounds, bounds[1:])]
        return list(self._executor.map(_pool_call, [fn] * len(chunks), chunks))

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> "ShelfPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _map(pool: ShelfPool | None, fn, items: list, library: ObjectLibrary, profile: Profile) -> list:
    if pool is None:
        return [fn(items, library, profile)]
    if pool.library is not library or pool.profile is not profile:
        raise ValueError("a ShelfPool serves the library and profile it was made with")
    return pool.map(fn, items)


def _rebuild_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple[list[str], float, float]:
    from hms.physics import REST_TEST_MOTION, REST_TEST_STEPS, ShelfWorld, rebuild_test
    from hms.placement import shelf_geometry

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
    ``max_penetration`` and stays put when rebuilt from them (``hms.physics.rebuild_test``).
    ``max_shelves``: a sample spread over the houses; ``pool``: processes to share the shelves.
    """
    shelves = _sample([(h.id, s) for h in houses for _, s in h.shelves()], max_shelves)
    parts = _map(pool, _rebuild_shelves, shelves, library, profile)
    summary = {
        "shelves_checked": len(shelves),
        "objects_checked": sum(len(s.objects) for _, s in shelves),
        "worst_penetration_mm": round(max((p[1] for p in parts), default=0.0) * 1000, 3),
        "worst_rest_motion_mm": round(max((p[2] for p in parts), default=0.0) * 1000, 3),
    }
    return [x for p in parts for x in p[0]], summary


def _sample(shelves: list, max_shelves: int | None) -> list:
    """``max_shelves`` evenly spread over ``shelves`` (all of them when None or fewer)."""
    if max_shelves is None or len(shelves) <= max_shelves:
        return shelves
    step = len(shelves) / max_shelves
    return [shelves[int(i * step)] for i in range(max_shelves)]


def _stored(library: ObjectLibrary, shelf) -> list:
    return [(o.id, library.get(o.model_id), o.scale, o.pose.position, o.pose.orientation)
            for o in shelf.objects if o.pose is not None]


def _rest_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple[list[str], float, str | None, float]:
    import math

    from hms.physics import AT_REST_MOTION, AT_REST_SECONDS, AT_REST_TILT, ShelfWorld, rest_test
    from hms.placement import shelf_geometry

    problems: list[str] = []
    worst_move, worst_tilt, worst_at = 0.0, 0.0, None
    world = ShelfWorld()
    try:
        for hid, s in shelves:
            for r in rest_test(world, shelf_geometry(s), library, profile.physics, _stored(library, s)):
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


def _first_worst(parts: list, value: int, where: int) -> tuple[float, str | None]:
    """The largest ``value`` over the chunks' results and where it is (the first such, as one
    pass over all shelves finds it)."""
    best, at = 0.0, None
    for p in parts:
        if p[value] > best:
            best, at = p[value], p[where]
    return best, at


def check_at_rest(houses: list[House], library: ObjectLibrary, profile: Profile,
                  max_shelves: int | None = None, pool: ShelfPool | None = None) -> tuple[list[str], dict]:
    """Every object stays at rest for ``AT_REST_SECONDS`` of simulation after its shelf is rebuilt
    from the stored poses (``hms.physics.rest_test``, the settling world's contact settings): it
    gets no farther than ``AT_REST_MOTION`` from its stored position nor turns more than
    ``AT_REST_TILT`` from its stored orientation. ``max_shelves``: a sample spread over the houses.
    ~50 ms a shelf."""
    import math

    from hms.physics import AT_REST_SECONDS

    shelves = _sample([(h.id, s) for h in houses for _, s in h.shelves()], max_shelves)
    parts = _map(pool, _rest_shelves, shelves, library, profile)
    worst_move, worst_at = _first_worst(parts, 1, 2)
    return [x for p in parts for x in p[0]], {
        "shelves_checked": len(shelves),
        "objects_checked": sum(len(s.objects) for _, s in shelves),
        "seconds_simulated": AT_REST_SECONDS,
        "worst_motion_mm": round(worst_move * 1000, 3),
        "worst_motion_at": worst_at,
        "worst_turn_deg": round(math.degrees(max((p[3] for p in parts), default=0.0)), 3),
    }


def _support_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple[list[str], Counter, int]:
    from hms.physics import posed_hulls, supports

    max_pile = profile.generation.max_pile
    problems: list[str] = []
    levels: Counter = Counter()
    n = 0
    for hid, s in shelves:
        for k, sp in supports(posed_hulls(library, _stored(library, s))).items():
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
    parts = _map(pool, _support_shelves, [(h.id, s) for h in houses for _, s in h.shelves()], library, profile)
    levels: Counter = Counter()
    for p in parts:
        levels.update(p[1])
    return [x for p in parts for x in p[0]], {
        "objects_checked": sum(p[2] for p in parts),
        "pile_levels": {str(k): v for k, v in sorted(levels.items(), key=str)},
        "max_pile": profile.generation.max_pile}


#: rendered depth of an object may lie this far outside the depth range of its collision hull at
#: its pose (the hull holds the visual mesh to within mesh_tools.HULL_TOLERANCE, 0.5 mm; the rest
#: is rasterisation)
DEPTH_TOLERANCE = 0.0015  # m


def _observe_shelves(shelves: list, library: ObjectLibrary, profile: Profile) -> tuple:
    from hms.observe import MIN_OBJECT_PIXELS
    from hms.paths import profile_dir
    from hms.physics import collision_file, hull_vertices, quat_to_matrix

    root = profile_dir(profile.name)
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
    parts = _map(pool, _observe_shelves, [(h.id, s) for h in houses for _, s in h.shelves()], library, profile)
    worst_depth, worst_depth_at = _first_worst(parts, 1, 2)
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
    from hms.dataset import load_shelf_layers, shelf_view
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
