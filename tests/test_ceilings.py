"""Table I's ceiling rows and the fair baseline (``hms.learning.ceilings``): the description
classifier, the Bayes classifier of place descriptions, and their rows in the ci table."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hms.learning.ceilings import DescriptionClassifier, PlaceCeiling, description_accuracy
from hms.learning.text import TextVectors


def _text(vectors: dict[str, list[float]]) -> TextVectors:
    return TextVectors("toy", 2, {k: np.asarray(v, dtype=np.float32) for k, v in vectors.items()})


class _Obj:
    def __init__(self, description, category):
        self.description, self.category, self.id = description, category, description


class _House:
    def __init__(self, *objs):
        self._objs = [_Obj(d, c) for d, c in objs]
        self.candidate_targets = [o.id for o in self._objs]

    def objects(self):
        return iter(self._objs)


def test_the_description_classifier_takes_the_nearest_category_centroid():
    # "cups" descriptions point along x, "bowls" along y; a description counts once per category
    text = _text({"red cup": [1, 0.1], "tall cup": [1, -0.1], "deep bowl": [0.1, 1], "wide bowl": [0.3, 1],
                  "mug": [0.9, 0.3], "dish": [0.2, 0.8]})
    houses = [_House(("red cup", "cups"), ("deep bowl", "bowls")), _House(("tall cup", "cups"), ("red cup", "cups"),
                                                                          ("wide bowl", "bowls"))]
    clf = DescriptionClassifier.fit(houses, text)
    assert clf.categories == ("bowls", "cups")
    assert clf.predict(text["mug"]) == "cups" and clf.predict(text["dish"]) == "bowls"
    assert clf.ranked(text["mug"]) == ["cups", "bowls"]
    acc = description_accuracy(clf, [("mug", "cups"), ("dish", "cups")], text)
    assert acc == {"encoder": "toy", "descriptions": 2, "top1": 0.5, "top3": 1.0}


def test_the_description_classifier_never_reads_a_held_out_models_description(ci_run, ci_profile):
    """The held-out models that the test targets are sit in training houses as well (never as
    targets there): the classifier is fit on the training targets only, so relabelling every
    other object of the training houses (the held-out models among them) changes nothing."""
    import copy

    from hms.dataset.stage import load_dataset
    from hms.learning.ceilings import held_out_targets
    from hms.learning.text import build_text_vectors

    train, test = load_dataset(ci_profile, "train"), load_dataset(ci_profile, "test")
    text = build_text_vectors(train + test, "glove", ci_profile.paths.features / "text_glove.npz")
    held = {d for d, _ in held_out_targets(test)}
    assert held & {o.description for h in train for o in h.objects()}, "the ci run has no held-out model in training houses"
    clf = DescriptionClassifier.fit(train, text)
    relabelled = copy.deepcopy(train)
    for h in relabelled:
        targets = set(h.candidate_targets or ())
        for o in h.objects():
            if o.id not in targets:
                o.category = "not_a_target"
    again = DescriptionClassifier.fit(relabelled, text)
    assert again.categories == clf.categories and "not_a_target" not in clf.categories
    np.testing.assert_array_equal(again.centroids, clf.centroids)


def _ci_splits(ci_profile):
    from hms.dataset.stage import load_dataset
    from hms.learning.features import featurise_split
    from hms.learning.text import build_text_vectors

    train, test = load_dataset(ci_profile, "train"), load_dataset(ci_profile, "test")
    text = build_text_vectors(train + test, "glove", ci_profile.paths.features / "text_glove.npz")
    return train, featurise_split(train, text, None, with_crops=False), text


def test_the_ceiling_is_the_best_classifier_of_its_inputs_on_the_samples_it_counted(ci_run, ci_profile):
    """On the training samples it was estimated from, the Bayes classifier of (place description,
    category) is right at least as often as any other function of the same inputs: here
    ``most_likely`` (room and label given the category), its majority flipped for one
    description, and every description answered by a coin."""
    from hms.learning.baselines import baseline_scores
    from hms.learning.ceilings import true_category
    from hms.learning.evaluate import table1_accuracy
    from hms.learning.sampler import Sampler
    from hms.world.priors import load_priors

    train, graphs, _ = _ci_splits(ci_profile)
    ceiling = PlaceCeiling(graphs, train, seed=3, draws=20)
    samples = Sampler(graphs, "train", 3).evaluation(20)  # the very draws it counted

    def accuracy(scores):
        return table1_accuracy(samples, scores, 0.5, 0, 10).container.value

    best = accuracy(ceiling.scores(graphs, train, samples, true_category))
    ml, _ = baseline_scores("most_likely", graphs, train, samples, load_priors(ci_profile, "train"))
    assert best >= accuracy(ml)
    # flip the answer for the most common description: strictly worse unless it was a tie
    key, (on_path, n) = max(ceiling.counts.items(), key=lambda kv: kv[1][1])
    assert 2 * on_path != n
    ceiling.counts[key] = [n - on_path, n]
    assert accuracy(ceiling.scores(graphs, train, samples, true_category)) < best
    rng = np.random.default_rng(0)
    ceiling.counts = {k: [int(rng.integers(0, 2)) * n, n] for k, (_, n) in ceiling.counts.items()}
    assert accuracy(ceiling.scores(graphs, train, samples, true_category)) <= best


def test_an_unseen_description_scores_no(ci_run, ci_profile):
    train, graphs, _ = _ci_splits(ci_profile)
    ceiling = PlaceCeiling(graphs, train, seed=0, draws=2)
    assert ceiling.score(("room", "attic", None, None), "unicorns") == 0.5  # thresholded: not on the path


def test_table1_has_the_ceiling_rows_and_the_fair_baseline(ci_run, ci_profile):
    df = pd.read_csv(ci_profile.paths.tables / "table1.csv").set_index("row")
    encoders = sorted({s.text_encoder for s in ci_profile.training.models.values()} | {"glove"})
    expected = ["ceiling_given_category"] + [f"{k}_{e}" for e in encoders
                                             for k in ("most_likely_inferred", "ceiling_inferred")]
    assert expected == [r for r in df.index if r.startswith(("ceiling", "most_likely_inferred"))]
    for row in expected:
        r = df.loc[row]
        lo, hi = (float(x) for x in r.container_ci95.split("-"))
        assert 0 <= lo <= r.container <= hi <= 100
        if row.startswith("ceiling"):  # the object ceiling beside the place ceiling
            lo, hi = (float(x) for x in r.object_ci95.split("-"))
            assert 0 <= lo <= r.object <= hi <= 100
        else:
            assert np.isnan(r.object)
    assert df.loc["ceiling_given_category"].kind == "ceiling"
    assert df.loc["most_likely_inferred_glove"].kind == "baseline (fair)"
    assert "held-out targets" in df.loc["ceiling_inferred_glove"].what


@pytest.mark.parametrize("inferred_right", [True, False])
def test_most_likely_reads_the_category_it_is_given(ci_run, ci_profile, inferred_right):
    """``most_likely`` with ``category_of`` returning the true category scores as the authors'
    row; with a wrong category, the target's room scores what that category's room scores."""
    from hms.dataset.stage import load_dataset
    from hms.learning.baselines import baseline_scores, most_likely_tables
    from hms.learning.ceilings import true_category
    from hms.learning.evaluate import evaluation_samples
    from hms.learning.features import ROOM, featurise_split
    from hms.learning.text import build_text_vectors
    from hms.world.priors import load_priors

    test = load_dataset(ci_profile, "test")
    text = build_text_vectors(test, "glove", None)
    graphs = featurise_split(test, text, None, with_crops=False)
    samples = evaluation_samples(graphs, 0, 2)
    priors = load_priors(ci_profile, "train")
    given, _ = baseline_scores("most_likely", graphs, test, samples, priors)
    if inferred_right:
        read, _ = baseline_scores("most_likely", graphs, test, samples, priors, true_category)
        assert all(np.array_equal(a.places, b.places) for a, b in zip(given, read))
        return
    wrong = sorted(priors.categories())[0]
    read, _ = baseline_scores("most_likely", graphs, test, samples, priors, lambda h, t: wrong)
    rooms, _ = most_likely_tables(priors)
    s, sc = samples[0], read[0]
    g = graphs[s.graph]
    room = next(i for k, i in enumerate(s.places) if g.place_level[i] == ROOM)
    label = test[s.graph].rooms[[r.id for r in test[s.graph].rooms].index(g.place_keys[room])].label
    assert sc.places[list(s.places).index(room)] == pytest.approx(rooms[wrong].get(label, 0.0))


# --- the ceilings at their two ends: inputs that determine the answer, inputs that carry nothing ---

def _one_target_houses(train, determined: bool):
    """The ci training houses, each with one candidate target, each container with one shelf
    (the target's shelf in its own container: a shelf pair of siblings would share a description
    whatever the labels), every container of one size; rooms and containers labelled ``yes`` on
    the target's path and ``no`` off it (``determined``) or all ``same``."""
    import copy

    out = []
    for h in copy.deepcopy(train):
        t = h.candidate_targets[0]
        path = next((r, c, s) for r in h.rooms for c in r.containers for s in c.shelves
                    if any(o.id == t for o in s.objects))
        for r in h.rooms:
            r.label = ("yes" if r is path[0] else "no") if determined else "same"
            for c in r.containers:
                c.label = ("yes" if c is path[1] else "no") if determined else "same"
                c.size = (1.0, 1.0, 1.0)
                c.shelves = [path[2]] if c is path[1] else c.shelves[:1]
        h.candidate_targets = [t]
        out.append(h)
    return out


def _accuracy(samples, places=None, objects=None):
    from hms.learning.evaluate import SampleScores, table1_accuracy

    scores = [SampleScores(np.zeros(len(s.places)) if places is None else p,
                           np.zeros(len(s.objects)) if objects is None else o)
              for s, p, o in zip(samples, places or [None] * len(samples), objects or [None] * len(samples))]
    return table1_accuracy(samples, scores, 0.5, 0, 10)


@pytest.mark.parametrize("determined, expected", [(True, 1.0), (False, 0.5)])
def test_the_place_ceiling_is_right_where_the_inputs_determine_the_answer_and_a_coin_where_they_carry_nothing(
        ci_run, ci_profile, determined, expected):
    from hms.learning.ceilings import true_category
    from hms.learning.features import featurise_split
    from hms.learning.sampler import Sampler
    from hms.learning.text import build_text_vectors

    houses = _one_target_houses(_ci_splits(ci_profile)[0], determined)
    graphs = featurise_split(houses, build_text_vectors(houses, "glove", None), None, with_crops=False)
    ceiling = PlaceCeiling(graphs, houses, seed=0, draws=20)
    samples = Sampler(graphs, "train", 1).evaluation(10)  # other draws of the same houses
    acc = _accuracy(samples, places=[s.places for s in ceiling.scores(graphs, houses, samples, true_category)])
    assert acc.container.nodes > 100 and acc.container.value == expected


@pytest.mark.parametrize("determined, expected", [(True, 1.0), (False, 0.5)])
def test_the_object_ceiling_is_right_where_the_inputs_determine_the_answer_and_a_coin_where_they_carry_nothing(
        ci_run, ci_profile, determined, expected):
    """Determined: every occluder of the target has a large box, every other object a small one.
    Nothing: every detected object has the same label and box."""
    from hms.learning.ceilings import ObjectCeiling, true_category
    from hms.learning.sampler import Sampler

    train, graphs, _ = _ci_splits(ci_profile)
    for h, g in zip(train, graphs):
        g.candidate_targets = g.candidate_targets[:1]
        occluders = set(g.targets[g.candidate_targets[0]].occluders.tolist()) if g.candidate_targets else set()
        for i in range(g.n_objects):
            g.obj_bbox[i] = (0.5, 0.5, 0.4, 0.4) if determined and i in occluders else (0.5, 0.5, 0.1, 0.1)
        if not determined:
            g.obj_labels = ["thing"] * g.n_objects
    ceiling = ObjectCeiling(graphs, train, seed=0, draws=20)
    samples = Sampler(graphs, "train", 1).evaluation(10)
    acc = _accuracy(samples, objects=ceiling.scores(graphs, train, samples, true_category))
    assert acc.object.nodes > 50 and acc.object.value == expected


def test_the_object_ceiling_backs_off_to_coarser_descriptions_then_says_no(ci_run, ci_profile):
    from hms.learning.ceilings import MIN_CELL, ObjectCeiling

    train, graphs, _ = _ci_splits(ci_profile)
    ceiling = ObjectCeiling(graphs, train, seed=0, draws=5)
    ceiling.counts = {("category", "cups", "cup", 1, 2): [MIN_CELL - 1, MIN_CELL - 1],  # too few: backs off
                      ("label", "cup", 1, 2): [MIN_CELL, 4 * MIN_CELL],
                      ("box", 3, 3): [3 * MIN_CELL, 4 * MIN_CELL]}
    assert ceiling.score(("cup", 1, 2), "cups") == 0.25
    assert ceiling.score(("plate", 3, 3), "cups") == 0.75  # an unseen label: its box cell
    assert ceiling.score(("plate", 0, 0), "cups") == 0.5  # nothing known: no
