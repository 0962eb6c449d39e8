"""Storage layout sampling: invariants over many houses, determinism, train/test priors."""

from __future__ import annotations

from collections import Counter

from hms.core.paths import assets_dir
from hms.layout.checks import check_layouts
from hms.layout.sampling import LayoutStats, sample_house
from hms.world.containers import load_container_models
from hms.world.priors import load_priors
from hms.world.scene_graph import House, dumps, to_jsonable


def _sample(profile, library, split, n, start=0):
    models = load_container_models(assets_dir() / profile.generation.containers)
    priors = load_priors(profile, split, container_models=models)
    stats = LayoutStats()
    return [sample_house(profile, priors, models, library, split, i, stats) for i in range(start, start + n)], stats


def test_invariants_hold_over_many_houses(ci_profile, ci_library):
    for split in ("train", "test"):
        houses, _ = _sample(ci_profile, ci_library, split, 40)
        g = ci_profile.generation
        problems, summary = check_layouts(houses, ci_profile.model_copy(update={"generation": g.model_copy(
            update={f"{split}_graphs": 40})}), split)
        assert problems == [], problems[:5]
        for h in houses:
            for c, s in h.shelves():
                assert 1 <= len({cat for _, cat in s.categories}) <= 2
                assert 4 <= len(s.objects) <= 15
                assert c.volume == c.size[0] * c.size[1] * c.size[2]
        assert summary["objects_per_shelf"]["min"] >= 4


def test_houses_look_like_the_papers(ci_profile, ci_library):
    """The paper: ~5.3 rooms, ~11.7 containers, ~14.7 shelves per house (train priors)."""
    houses, _ = _sample(ci_profile, ci_library, "train", 40)
    mean = {k: sum(h.counts()[k] for h in houses) / len(houses) for k in ("rooms", "containers", "shelves")}
    assert 4.0 <= mean["rooms"] <= 6.0
    assert 9.0 <= mean["containers"] <= 13.5
    assert 11.0 <= mean["shelves"] <= 17.0


def test_same_seed_same_house_different_index_different_house(ci_profile, ci_library):
    a, _ = _sample(ci_profile, ci_library, "train", 3)
    b, _ = _sample(ci_profile, ci_library, "train", 3)
    assert dumps([to_jsonable(h) for h in a]) == dumps([to_jsonable(h) for h in b])
    assert dumps(to_jsonable(a[0])) != dumps(to_jsonable(a[1]))
    # a house does not depend on which houses were sampled before it (shards are independent)
    c, _ = _sample(ci_profile, ci_library, "train", 1, start=2)
    assert dumps(to_jsonable(c[0])) == dumps(to_jsonable(a[2]))


def test_test_split_uses_test_priors(ci_profile, ci_library):
    test_houses, _ = _sample(ci_profile, ci_library, "test", 60)
    train_houses, _ = _sample(ci_profile, ci_library, "train", 60)
    test_priors = Counter(c.prior for h in test_houses for c in h.containers())
    train_priors = Counter(c.prior for h in train_houses for c in h.containers())
    assert {"clothes_shelves", "snack_cabinet"} & set(test_priors)
    assert not {"clothes_shelves", "snack_cabinet", "anomaly_canned_cabinet"} & set(train_priors)


def test_scene_graph_round_trips_through_json(ci_profile, ci_library):
    import json

    (h,), _ = _sample(ci_profile, ci_library, "train", 1)
    again = House.from_dict(json.loads(dumps(to_jsonable(h))))
    assert dumps(to_jsonable(again)) == dumps(to_jsonable(h))


def _with(profile, split, n):
    return profile.model_copy(update={"generation": profile.generation.model_copy(update={f"{split}_graphs": n})})


def test_container_presence_and_rooms_follow_the_priors(ci_profile, ci_library):
    """Layouts drop nothing: every container's presence rate and its rooms pass the binomial
    and chi-square tests against the priors over many houses (the issue found rates far off)."""
    for split in ("train", "test"):
        houses, stats = _sample(ci_profile, ci_library, split, 300)
        priors = load_priors(ci_profile, split)
        problems, summary = check_layouts(houses, _with(ci_profile, split, 300), split, priors=priors)
        assert problems == [], problems[:5]
        fid = summary["priors"]
        always = [k for k, v in fid.items() if v["prior"] == 1.0]
        assert always and all(fid[k]["present"] == 300 for k in always)
        # about 1 in 20 containers may fall outside its 95% interval by chance; far more would not
        assert len(summary["containers_outside_ci95"]) <= max(2, len(fid) // 8)
        assert "container_dropped_empty" not in stats.counts and "shelf_dropped_too_few_objects" not in stats.counts


def test_prior_check_fails_when_containers_go_missing_or_move(ci_profile, ci_library):
    houses, _ = _sample(ci_profile, ci_library, "train", 200)
    priors = load_priors(ci_profile, "train")
    always = next(cp.name for cp in priors.containers if cp.absent_prob == 0.0)
    # drop that container from a third of the houses (what exhausted categories did before)
    for h in houses[::3]:
        for r in h.rooms:
            r.containers = [c for c in r.containers if c.prior != always]
        h.rooms = [r for r in h.rooms if r.containers]
    problems, _ = check_layouts(houses, _with(ci_profile, "train", 200), "train", priors=priors)
    assert any(always in p and "present in" in p for p in problems), problems[:3]
    # move every container of a multi-room prior into one of its rooms
    houses, _ = _sample(ci_profile, ci_library, "train", 200)
    cp = next(cp for cp in priors.containers if len(cp.rooms) >= 2 and min(p for _, p in cp.rooms) >= 0.2)
    room = cp.rooms[0][0]
    for h in houses:
        for r in h.rooms:
            moved = [c for c in r.containers if c.prior == cp.name]
            if moved and r.label != room:
                r.containers = [c for c in r.containers if c.prior != cp.name]
                target = next((x for x in h.rooms if x.label == room), None)
                if target is None:
                    from hms.world.scene_graph import Room

                    target = Room(id=f"r{len(h.rooms)}", label=room)
                    h.rooms.append(target)
                target.containers += moved
    problems, _ = check_layouts(houses, _with(ci_profile, "train", 200), "train", priors=priors)
    assert any(cp.name in p and "chi-square" in p for p in problems), problems[:3]


def test_models_never_twice_on_a_shelf_but_may_repeat_in_a_house(ci_profile, ci_library):
    from hms.objects.held_out import held_out_set

    held = held_out_set(ci_library, ci_profile)
    repeated = 0
    for split in ("train", "test"):
        houses, _ = _sample(ci_profile, ci_library, split, 40)
        for h in houses:
            uses = Counter(o.model_id for o in h.objects())
            repeated += sum(1 for n in uses.values() if n > 1)
            for _, s in h.shelves():
                assert len({o.model_id for o in s.objects}) == len(s.objects)
            if split == "test":
                assert all(uses[m] <= 1 for m in held), h.id
            # a model repeats only once its category's models are all in the house (in test houses a
            # held-out model may be swapped in afterwards, freeing another)
            for m, n in uses.items():
                if n > 1 and split == "train":
                    cat = ci_library.get(m).category
                    assert all(uses[x.id] >= 1 for x in ci_library.by_category()[cat]), (h.id, m)
    assert repeated > 0  # the ci library (6 models a category) runs out in some houses


def test_layout_check_refuses_a_model_twice_on_a_shelf_and_a_repeated_held_out_model(ci_profile, ci_library):
    from hms.objects.held_out import held_out_set

    held = held_out_set(ci_library, ci_profile)
    houses, _ = _sample(ci_profile, ci_library, "test", 2)
    prof = _with(ci_profile, "test", 2)
    assert check_layouts(houses, prof, "test", held_out=held)[0] == []
    _, shelf = next(iter(houses[0].shelves()))
    a, b = shelf.objects[0], shelf.objects[1]
    b.model_id = a.model_id
    problems, _ = check_layouts(houses, prof, "test", held_out=held)
    assert any("on one shelf" in p for p in problems), problems
    houses, _ = _sample(ci_profile, ci_library, "test", 2)
    h = houses[0]
    held_obj = next(o for o in h.objects() if o.model_id in held)
    other = next(o for _, s in h.shelves() for o in s.objects if all(x.model_id != held_obj.model_id for x in s.objects))
    other.model_id = held_obj.model_id
    problems, _ = check_layouts(houses, prof, "test", held_out=held)
    assert any("held-out model" in p for p in problems), problems


def test_category_once_per_house_stocks_each_category_on_one_shelf_and_drops_the_rest(ci_profile, ci_library):
    """``generation.category_once_per_house`` (the authors' generator): in every house each
    category on one shelf at most, the first in the priors' container order; shelves and
    containers left with nothing dropped; the checks pass (presence no longer tested). The
    default stocks a category on several shelves of a house."""
    def cats_per_house(houses):
        return [Counter(cat for _, s in h.shelves() for cat in {c for _, c in s.categories}) for h in houses]

    default, _ = _sample(ci_profile, ci_library, "train", 30)
    assert any(n > 1 for c in cats_per_house(default) for n in c.values())
    g = ci_profile.generation.model_copy(update={"category_once_per_house": True, "train_graphs": 30})
    once_profile = ci_profile.model_copy(update={"generation": g})
    once, stats = _sample(once_profile, ci_library, "train", 30)
    assert all(n == 1 for c in cats_per_house(once) for n in c.values())
    assert all({o.category for o in s.objects} <= {c for _, c in s.categories} for h in once for _, s in h.shelves())
    assert stats.counts["categories_already_in_house"] > 0 and stats.counts["containers_dropped_category_once"] > 0
    assert sum(h.counts()["containers"] for h in once) < sum(h.counts()["containers"] for h in default)
    # the first shelf that draws a category keeps it: replayed in the priors' container order,
    # each shelf holds exactly its prior's categories not stocked before it
    priors = load_priors(once_profile, "train")
    order = {cp.name: k for k, cp in enumerate(priors.containers)}
    for h in once:
        stocked = set()
        for c in sorted(h.containers(), key=lambda c: order[c.prior]):
            cp = priors.containers[order[c.prior]]
            expected = []
            for sp in cp.shelves:
                left = [(side, cat) for side, cat in sp.categories if cat not in stocked]
                stocked |= {cat for _, cat in left}
                if left:
                    expected.append((sp.slot, left))
            assert [(s.slot, s.categories) for s in c.shelves] == expected, (h.id, c.prior)
    problems, summary = check_layouts(once, once_profile, "train", priors=load_priors(once_profile, "train"))
    assert problems == [] and summary["presence_tested"] is False
