"""Every model's description names one model: the target is given to the search only as its text."""

from __future__ import annotations

import re
from collections import defaultdict
from types import SimpleNamespace

import numpy as np
import pytest

from hms.objects.catalogue import load_catalogue, real_descriptions
from hms.objects.library import duplicate_descriptions, normalise_description
from hms.objects.procedural import GENERATORS, generate_model, procedural_descriptions
from hms.world.priors import load_categories


def _models(pairs):
    return [SimpleNamespace(id=i, description=d) for i, d in pairs]


def test_duplicate_descriptions_finds_shared_ones():
    models = _models([("a", "Red mug"), ("b", "blue mug"), ("c", "  red   MUG "), ("d", "red mugs"), ("e", "red mug")])
    assert duplicate_descriptions(models) == {"red mug": ["a", "c", "e"]}
    assert duplicate_descriptions(models[:2]) == {}


def test_shipped_catalogue_descriptions_are_unique():
    entries = load_catalogue()  # refuses shared descriptions itself
    real = [e for e in entries if e.source != "procedural"]
    assert duplicate_descriptions(real) == {}
    for e in real:  # how a person names the object, not an id or a numbered copy
        assert not re.search(r"[()_]|\s\d+$", e.description), (e.id, e.description)


def _library_descriptions(variants: int, seed: int) -> list[tuple[str, str]]:
    return [(f"proc_{c}_{i:02d}", d) for c in sorted(load_categories())
            for i, d in enumerate(procedural_descriptions(c, variants, seed))]


def test_ci_library_descriptions_are_unique(ci_library, ci_profile):
    """The library the ci profile builds (procedural, 6 per category): the session's ci run's,
    which its object_library asset built."""
    lib = ci_library
    assert len(lib) == 6 * len(load_categories())
    assert duplicate_descriptions(lib.models) == {}
    assert sorted((m.id, m.description) for m in lib.models) == sorted(_library_descriptions(6, ci_profile.seed))


@pytest.mark.parametrize("variants, seed", [(12, 0), (12, 1), (16, 7)])
def test_procedural_descriptions_are_unique_with_more_variants(variants, seed):
    pairs = _library_descriptions(variants, seed)
    assert len(pairs) == variants * len(GENERATORS)
    assert duplicate_descriptions(_models(pairs)) == {}
    for _, d in pairs:  # made from what was drawn, not numbered
        assert not re.search(r"\d", d), d
    assert pairs == _library_descriptions(variants, seed)  # the same seed, the same texts


def test_generated_models_carry_the_drawn_descriptions(tmp_path):
    """Built one at a time, models get the descriptions of the chain (plating's third model is
    drawn again at seed 0: its first draw repeats the second model's)."""
    for cat in ("plating", "sports"):
        models = [generate_model(cat, i, 0, tmp_path, cat) for i in range(4)]
        assert [m.description for m in models] == procedural_descriptions(cat, 4, 0)


def test_procedural_models_avoid_the_catalogue_descriptions():
    """In a catalogue library the procedural fill must not repeat a real model's description."""
    first = procedural_descriptions("veggies", 1, 0)[0]
    assert procedural_descriptions("veggies", 1, 0, avoid={first.upper()})[0] != first
    real = real_descriptions()
    counts = defaultdict(int)
    for e in load_catalogue():
        if e.source == "procedural":
            counts[e.category] = max(counts[e.category], int(e.locator) + 1)
    pairs = [(e.id, e.description) for e in load_catalogue() if e.source != "procedural"]
    for cat, n in counts.items():
        pairs += [(f"proc_{cat}_{i:02d}", d) for i, d in enumerate(procedural_descriptions(cat, n, 0, avoid=real))]
    assert duplicate_descriptions(_models(pairs)) == {}


def test_categories_never_share_a_description():
    """Models of different categories are drawn independently: their vocabularies must not meet."""
    owner: dict[str, set[str]] = defaultdict(set)
    for cat, gen in GENERATORS.items():
        for k in range(200):
            owner[normalise_description(gen(np.random.default_rng([k, 99]))[1])].add(cat)
    assert {d: c for d, c in owner.items() if len(c) > 1} == {}


def test_a_category_out_of_descriptions_is_an_error():
    with pytest.raises(ValueError, match=r"procedural pans: .*run out of distinct models"):
        procedural_descriptions("pans", 60, 0)


def test_library_check_refuses_shared_descriptions(ci_library):
    """The object_library asset check (hms.objects.checks.check_library) names models sharing a description."""
    import dataclasses

    from hms.objects.checks import check_library
    from hms.objects.library import ObjectLibrary

    assert not [p for p in check_library(ci_library, set())[0] if "description" in p]
    a, b = ci_library.models[0], ci_library.models[1]
    broken = ObjectLibrary(root=ci_library.root, models=[a, dataclasses.replace(b, description=a.description.upper())]
                           + list(ci_library.models[2:]))
    problems, _ = check_library(broken, set())
    assert any("names 2 models" in p and a.id in p and b.id in p for p in problems), problems
