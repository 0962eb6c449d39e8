"""Storage layout sampling: invariants over many houses, determinism, train/test priors."""

from __future__ import annotations

from collections import Counter

from hms.containers import load_container_models
from hms.layout import LayoutStats, sample_house
from hms.paths import assets_dir
from hms.priors import load_priors
from hms.scene_graph import House, dumps, to_jsonable
from hms.verify import check_layouts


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
        assert summary["objects_per_shelf"][0] >= 4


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
