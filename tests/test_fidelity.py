"""Dataset fidelity (issue 8): physics keeps what the priors ask for, targets are unambiguous and
findable, and the split check refuses houses that break those rules."""

from __future__ import annotations

import copy
from collections import Counter

import pytest

from hms.dataset.checks import check_split
from hms.dataset.stage import load_dataset
from hms.houses.plan import load_houses


def _tight_house(ci_profile, ci_library):
    """A house with one shelf far too narrow for its objects at their real size."""
    from hms.core.paths import assets_dir
    from hms.layout.sampling import sample_house
    from hms.world.containers import load_container_models
    from hms.world.priors import load_priors

    models = load_container_models(assets_dir() / ci_profile.generation.containers)
    h = sample_house(ci_profile, load_priors(ci_profile, "train", models), models, ci_library, "train", 0)
    room = h.rooms[0]
    c = room.containers[0]
    s = c.shelves[0]
    by_cat = ci_library.by_category()
    cat = max(by_cat, key=lambda k: sorted(m.extents[0] * m.extents[1] for m in by_cat[k])[0])  # the bulkiest
    models_sorted = sorted(by_cat[cat], key=lambda m: m.id)[:4]
    for i, (o, m) in enumerate(zip(s.objects[:4], models_sorted)):
        o.model_id, o.category, o.class_label, o.description, o.side = m.id, cat, m.class_label, m.description, "whole"
        o.scale = 1.0
    s.objects = s.objects[:4]
    s.categories = [("whole", cat)]
    # a shelf as wide as about 3.3 of the smallest footprints of that category side by side
    w = min(m.extents[0] for m in models_sorted)
    s.width = round(3.3 * w, 4)
    s.depth = round(1.2 * max(m.extents[1] for m in models_sorted), 4)
    c.shelves, room.containers, h.rooms = [s], [c], [room]
    return h, s


def test_a_shelf_too_small_at_real_size_is_placed_again_smaller(ci_profile, ci_library):
    from hms.physics.placement import place_house
    from hms.physics.world import ShelfWorld

    h, _ = _tight_house(ci_profile, ci_library)
    world = ShelfWorld()
    try:
        never = ci_profile.model_copy(update={"generation": ci_profile.generation.model_copy(update={"fit_scales": ()})})
        h1 = copy.deepcopy(h)
        stats1 = place_house(h1, ci_library, never, world)
        h2 = copy.deepcopy(h)
        stats2 = place_house(h2, ci_library, ci_profile, world)
    finally:
        world.close()
    # without refitting the shelf cannot take its minimum and the house loses it (and its container)
    assert stats1["shelves_dropped_below_minimum"] == 1 and not h1.rooms
    assert stats2["shelf_refit"] >= 1 and stats2["shelves_dropped_below_minimum"] == 0
    (_, s2), = list(h2.shelves())
    assert len(s2.objects) >= ci_profile.generation.objects_per_shelf[0]
    assert s2.settle["scaled_to_fit"] in ci_profile.generation.fit_scales
    assert all(o.scale <= 1.0 * s2.settle["scaled_to_fit"] + 1e-6 for o in s2.objects)
    # only the kept attempt is counted as the shelf's outcome
    assert stats2["shelves"] == 1 and stats2["refit_steps"] > 0


def test_a_refit_attempt_left_below_the_minimum_skips_the_stored_shelf_tests_and_changes_nothing(
        ci_profile, ci_library, monkeypatch):
    """An attempt that settling already leaves below the shelf minimum is thrown away for a
    smaller refit: its rebuild and unseen-object tests (which only ever drop objects) are skipped,
    and the house comes out exactly as when every attempt is tested."""
    import hms.physics.placement as placement
    from hms.physics.world import ShelfWorld
    from hms.world.scene_graph import to_jsonable

    h, _ = _tight_house(ci_profile, ci_library)
    calls = []
    real_unstable, real_place_shelf = placement._unstable, placement.place_shelf
    monkeypatch.setattr(placement, "_unstable", lambda *a, **k: calls.append(1) or real_unstable(*a, **k))
    world = ShelfWorld()
    try:
        skipped = copy.deepcopy(h)
        stats_skipped = placement.place_house(skipped, ci_library, ci_profile, world)
        n_skipped = len(calls)
        monkeypatch.setattr(placement, "place_shelf",
                            lambda *a, **k: real_place_shelf(*a, **{**k, "short_is_discarded": False}))
        calls.clear()
        tested = copy.deepcopy(h)
        stats_tested = placement.place_house(tested, ci_library, ci_profile, world)
        n_tested = len(calls)
    finally:
        world.close()
    assert stats_skipped["shelf_refit"] >= 1 and n_skipped < n_tested
    assert to_jsonable(skipped) == to_jsonable(tested) and stats_skipped == stats_tested


def test_fidelity_metadata_from_the_workers_counts_equals_reading_the_houses(ci_run, ci_profile):
    """The layouts and placements assets report the priors tests from the counts their workers
    took of the houses they wrote (no second read of every house); with a shard's counts missing
    (shards written before they existed) they read the houses, with the same result."""
    from hms.houses.fidelity import FIDELITY, fidelity_of_stats
    from hms.layout.stage import build_layouts
    from hms.physics.stage import build_placements
    from pipeline.assets.generation import _fidelity

    def values(meta):
        return {k: getattr(v, "value", v) for k, v in meta.items()}

    for stage, build in (("layouts", build_layouts), ("placements", build_placements)):
        stats = build(ci_profile).stats  # every shard reused: the stats their workers saved
        assert stats[f"{FIDELITY}train/houses"] == ci_profile.generation.train_graphs
        assert fidelity_of_stats(ci_profile, stats) is not None
        from_houses = values(_fidelity(ci_profile, stage, {}))
        assert values(_fidelity(ci_profile, stage, stats)) == from_houses
        assert from_houses["objects_per_shelf_mean"] > 0 and "| train |" in from_houses["priors_fidelity"]
        short = dict(stats)
        short[f"{FIDELITY}test/houses"] -= 1  # one house's shard without its counts
        assert fidelity_of_stats(ci_profile, short) is None
        assert values(_fidelity(ci_profile, stage, short)) == from_houses


def test_physics_keeps_every_container_of_the_layouts(ci_run, ci_profile):
    """Physics may leave out a shelf it cannot fill, never a container the priors put there."""
    for split in ("train", "test"):
        lay = load_houses(ci_profile, "layouts", split)
        pla = load_houses(ci_profile, "placements", split)
        assert [sorted(c.prior for c in h.containers()) for h in lay] == \
            [sorted(c.prior for c in h.containers()) for h in pla]


def test_targets_are_unique_findable_and_hidden(ci_run, ci_profile):
    for split in ("train", "test"):
        for h in load_dataset(ci_profile, split):
            uses = Counter(o.model_id for o in h.objects())
            objs = {o.id: o for o in h.objects()}
            for t in (h.candidate_targets or []) + ([h.target] if h.target else []):
                o = objs[t]
                assert uses[o.model_id] == 1 and o.removals is not None and o.visibility < 0.7


def test_target_candidates_leave_out_repeated_and_unreachable_objects(ci_run, ci_profile):
    from hms.dataset.targets import target_candidates

    h = next(h for h in load_dataset(ci_profile, "train") if h.candidate_targets)
    t = h.candidate_targets[0]
    assert t in [o.id for o in target_candidates(h, 0.7)]
    objs = {o.id: o for o in h.objects()}
    # a second object of the target's model anywhere in the house makes it ambiguous
    other = next(o for o in h.objects() if o.id != t and o.category == objs[t].category) \
        if any(o.id != t and o.category == objs[t].category for o in h.objects()) else next(o for o in h.objects() if o.id != t)
    saved = other.model_id
    other.model_id = objs[t].model_id
    assert t not in [o.id for o in target_candidates(h, 0.7)]
    other.model_id = saved
    objs[t].removals = None  # no feasible removal sequence: never a target
    assert t not in [o.id for o in target_candidates(h, 0.7)]


@pytest.mark.parametrize("breakage", ["duplicate_model", "duplicate_description", "unreachable"])
def test_split_check_refuses_ambiguous_or_unreachable_targets(ci_run, ci_profile, ci_library, breakage):
    from hms.objects.held_out import held_out_set

    held = held_out_set(ci_library, ci_profile)
    houses = {s: load_dataset(ci_profile, s) for s in ("train", "test")}
    assert check_split(houses, held, 0.7)[0] == []
    h = houses["test"][0]
    objs = {o.id: o for o in h.objects()}
    t = objs[h.target]
    other = next(o for o in h.objects() if o.id != t.id)
    if breakage == "duplicate_model":
        other.model_id = t.model_id
    elif breakage == "duplicate_description":
        other.description = t.description.upper() + " "
    else:
        t.removals = None
    problems, _ = check_split(houses, held, 0.7)
    assert any(h.id in p and ("ambiguous" in p or "cannot be uncovered" in p) for p in problems), problems
