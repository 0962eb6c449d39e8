"""Profile and prior validation: bad input stops with an error naming the file and the key."""

from __future__ import annotations

import pytest
import yaml

from hms.core.config import available_profiles
from hms.core.errors import ConfigError
from hms.profiles import load_profile
from hms.world.priors import load_priors


def test_shipped_profiles_are_valid():
    assert {"ci", "quick", "paper"} <= set(available_profiles())
    paper = load_profile("paper")
    assert (paper.generation.train_graphs, paper.generation.test_graphs) == (1000, 500)


def test_unknown_profile_lists_the_available_ones():
    with pytest.raises(ConfigError, match=r"unknown profile 'nope'.*available: .*ci"):
        load_profile("nope")


def test_unknown_key_is_named(profile_file):
    path = profile_file(edit=lambda d: d["generation"].update(trian_graphs=3))
    with pytest.raises(ConfigError) as e:
        load_profile(path)
    assert str(path) in str(e.value) and "generation.trian_graphs" in str(e.value) and "unknown key" in str(e.value)


def test_wrong_type_is_named(profile_file):
    path = profile_file(edit=lambda d: d["generation"].update(train_graphs="many"))
    with pytest.raises(ConfigError, match=r"generation\.train_graphs"):
        load_profile(path)


def test_negative_count_is_refused(profile_file):
    path = profile_file(edit=lambda d: d["generation"].update(test_graphs=-1))
    with pytest.raises(ConfigError, match=r"generation\.test_graphs.*greater than or equal to 1 \(got -1\)"):
        load_profile(path)


def test_inverted_range_is_refused(profile_file):
    path = profile_file(edit=lambda d: d["generation"].update(objects_per_shelf=[15, 4]))
    with pytest.raises(ConfigError, match="objects_per_shelf"):
        load_profile(path)


def test_name_must_match_file(profile_file, tmp_path):
    path = profile_file(name="other")
    renamed = tmp_path / "mismatch.yaml"
    renamed.write_text(path.read_text())
    with pytest.raises(ConfigError, match="must match the file name"):
        load_profile(renamed)


def _priors_variant(tmp_path, edit):
    from hms.core.paths import assets_dir

    data = yaml.safe_load((assets_dir() / "priors" / "train.yaml").read_text())
    edit(data["containers"])
    path = tmp_path / "bad_priors.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["kitchen_fridge"]["rooms"].update(kitchen=0.5), r"kitchen_fridge\.rooms: probabilities sum to 0\.55"),
        (lambda c: c["kitchen_fridge"].update(absent_prob=1.5), r"kitchen_fridge\.absent_prob: must be a probability"),
        (lambda c: c["kitchen_fridge"]["shelves"]["upper_shelf"].update(left=["unicorns"]), r"unknown category 'unicorns'"),
        (lambda c: c["kitchen_fridge"]["rooms"].update(attic=0.0), r"rooms\.attic: unknown room"),
        (lambda c: c["kitchen_fridge"].update(label="wardrobe"), r"kitchen_fridge\.label: 'wardrobe' is not a container label"),
        (lambda c: c["kitchen_fridge"]["shelves"]["upper_shelf"].update(whole=["fruit"]), r"'whole' cannot be combined"),
        (lambda c: c["kitchen_fridge"]["shelves"]["upper_shelf"].update(left=["dairy", "dairy"]), r"listed twice"),
    ],
)
def test_bad_priors_are_named(profile_file, tmp_path, edit, message):
    bad = _priors_variant(tmp_path, edit)
    path = profile_file(edit=lambda d: d["generation"].update(priors_train=str(bad)))
    with pytest.raises(ConfigError, match=message) as e:
        load_profile(path)
    assert str(bad) in str(e.value)


def test_train_and_test_priors_differ(ci_profile):
    train, test = load_priors(ci_profile, "train"), load_priors(ci_profile, "test")
    names_train = {c.name for c in train.containers}
    names_test = {c.name for c in test.containers}
    assert len(names_train) == 20 and len(names_test) == 23
    assert names_test - names_train == {"anomaly_canned_cabinet", "clothes_shelves", "snack_cabinet"}
    assert train.categories() == test.categories() and len(train.categories()) == 26


def test_category_without_models_is_reported(ci_library):
    with pytest.raises(ConfigError, match=r"categor.*unicorns.*no object models"):
        ci_library.check_covers({"fruit", "unicorns"}, "priors of test")


def test_model_cache_size_is_not_in_the_digest_but_its_use_is(profile_file):
    """How many models a render process keeps loaded changes only speed; whether it keeps any
    changes a few pixels' colours (see test_render), so that re-renders."""
    def render_digest(n):
        path = profile_file(edit=lambda d: d.setdefault("render", {}).update(cached_models=n))
        return load_profile(path).digest("render")

    assert render_digest(400) == render_digest(50)
    assert render_digest(400) != render_digest(0)
    width = load_profile(profile_file(edit=lambda d: d.setdefault("render", {}).update(width=160)))
    assert width.digest("render") != render_digest(400)


def test_options_added_later_leave_the_digest_alone_at_their_default_and_change_it_otherwise():
    """A run made before an option existed is reused: at its default the option is not in the
    digest (the digest is the hash of the dump without it); at another value the digest moves."""
    import hashlib
    import json

    from hms.core.config import LATER_OPTIONS
    from hms.profiles import load_profile

    p = load_profile("ci")
    data = p.model_dump(mode="json")
    data["render"]["cached_models"] = data["render"]["cached_models"] > 0
    data["training"].pop("processes")
    for section, options in LATER_OPTIONS.items():
        for key in options:
            del data[section][key]
    for spec in data["training"]["models"].values():
        del spec["target_text"], spec["seed"], spec["text_scale"], spec["box_area"]
    assert p.digest() == hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]
    changed = {"generation": ("category_once_per_house", True), "render": ("crops", "closeup"),
               "search": ("thresholds", "carried")}
    assert set(changed) == set(LATER_OPTIONS)
    for section, (key, value) in changed.items():
        q = p.model_copy(update={section: getattr(p, section).model_copy(update={key: value})})
        assert q.digest(section) != p.digest(section), (section, key)
    for key, value in (("target_text", "category"), ("seed", 3), ("text_scale", 10.0), ("box_area", True)):
        models = {**p.training.models, "hms": p.training.models["hms"].model_copy(update={key: value})}
        q = p.model_copy(update={"training": p.training.model_copy(update={"models": models})})
        assert q.digest("training") != p.digest("training"), key
