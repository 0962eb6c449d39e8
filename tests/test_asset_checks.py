"""Every asset check as Dagster runs it (the check's definition invoked with the profile resource)
fails on broken data, naming the problem; on the intact ci run it passes.

``tests/test_checks.py`` feeds broken data to the library functions behind the checks; this file
holds the checks themselves to it, so that what a check wraps (which houses it loads, with which
priors, held-out set and thresholds, how problems become a failed result) can fail too. The data
is broken in memory (the loaders return altered houses) or, for the file checks, on disk and put
back afterwards."""

from __future__ import annotations

import dataclasses
import re

import hms.dataset.stage
import pytest

import pipeline.checks as checks
from pipeline.assets.search import search_files_intact
from pipeline.resources import HMSProfile


def _run(check, profile):
    result = check(hms=HMSProfile(profile=profile.source))
    problems = result.metadata["problems"].value
    listed = result.metadata["first_problems"].value
    return result.passed, problems, listed


def _first_shelf(houses, min_objects=2):
    for h in houses:
        for room in h.rooms:
            for c in room.containers:
                for s in c.shelves:
                    if len(s.objects) >= min_objects:
                        return h, s
    raise AssertionError("no shelf with objects")


def _broken_loader(real, breaks):
    """``real`` loader with ``breaks(houses)`` applied to what it returns for the train split."""

    def load(profile, *args):
        houses = real(profile, *args)
        if args[-1] == "train":
            breaks(houses)
        return houses

    return load


def _other_category(houses):
    h, s = _first_shelf(houses)
    s.objects[0].category = "unicorns"  # no shelf stores these
    return s.objects[0].id


def _float_object(houses):
    h, s = _first_shelf(houses)
    o = s.objects[0]
    x, y, z = o.pose.position
    o.pose = dataclasses.replace(o.pose, position=(x, y, z + 0.25))  # 25 cm above where it settled


def _wrong_visibility(houses):
    h, s = _first_shelf(houses)
    o = next(o for o in s.objects if o.detected)
    o.visibility = 0.0  # still marked detected, no longer visible


IN_MEMORY = [
    ("layouts_valid", "load_houses", _other_category, r"train_00000/.*unicorns"),
    ("placements_verified", "load_houses", _float_object, r"train_00000/\S+: nothing carries it"),
    ("visibility_consistent", "load_houses", _wrong_visibility, r"train_00000/\S+: stored visibility 0\.0 != "),
]


def test_every_check_passes_on_the_intact_run(ci_run, ci_profile):
    for check in (checks.library_complete, checks.layouts_valid, checks.placements_verified,
                  checks.visibility_consistent, checks.split_rules, *checks.FILE_CHECKS, search_files_intact):
        passed, n, listed = _run(check, ci_profile)
        assert passed and n == 0, (check.check_key.name, listed)


@pytest.mark.parametrize("name,loader,breaks,needle", IN_MEMORY, ids=[c[0] for c in IN_MEMORY])
def test_check_fails_on_broken_houses(ci_run, ci_profile, monkeypatch, name, loader, breaks, needle):
    monkeypatch.setattr(checks, loader, _broken_loader(getattr(checks, loader), breaks))
    passed, n, listed = _run(getattr(checks, name), ci_profile)
    assert not passed and n >= 1, listed
    assert re.search(needle, listed), listed


APART = ("layouts_valid", "placements_verified", "visibility_consistent", "split_rules")


def test_the_checks_that_read_the_houses_run_apart_to_the_same_results(ci_run, ci_profile, runs_dir, monkeypatch):
    """From ``WORKER_MIN_HOUSES`` houses (paper's 1,500; not ci's 6) the checks that read every
    house run in a process of their own (``hms run``'s process keeps none of what they read): the
    results of a run here; a broken loader patched in this process does not reach them, and a
    house broken on disk fails them as it fails the check run here."""
    from hms.houses.plan import shard_path
    from hms.world.scene_graph import read_houses, write_houses

    here = {n: _run(getattr(checks, n), ci_profile) for n in APART}
    counts = hms.dataset.stage.candidate_counts(ci_profile)  # the dataset asset's metadata, read apart too
    monkeypatch.setattr(checks, "WORKER_MIN_HOUSES", 0)
    monkeypatch.setattr(checks, "load_houses", _broken_loader(checks.load_houses, _other_category))
    monkeypatch.setattr(hms.dataset.stage, "load_dataset", lambda profile, split: [])
    apart = {n: _run(getattr(checks, n), ci_profile) for n in APART}
    assert apart == here and all(passed for passed, _, _ in apart.values()), apart
    assert checks.run_apart(hms.dataset.stage.candidate_counts, ci_profile) == counts and len(counts) == 4, counts
    monkeypatch.undo()
    path = shard_path(ci_profile, "layouts", "train", 0)
    meta, houses = read_houses(path)
    kept = path.read_bytes()
    _other_category(houses)
    write_houses(path, houses, meta)
    try:
        found = [_run(checks.layouts_valid, ci_profile)]
        monkeypatch.setattr(checks, "WORKER_MIN_HOUSES", 0)
        found.append(_run(checks.layouts_valid, ci_profile))
    finally:
        path.write_bytes(kept)
    assert found[0] == found[1] and not found[1][0] and re.search(r"train_00000/.*unicorns", found[1][2]), found


def test_library_check_fails_on_a_category_without_models(ci_run, ci_profile, monkeypatch):
    real = checks.load_priors

    def with_unicorns(profile, split):
        priors = real(profile, split)
        cats = priors.categories() | {"unicorns"}
        object.__setattr__(priors, "categories", lambda: cats)
        return priors

    monkeypatch.setattr(checks, "load_priors", with_unicorns)
    passed, n, listed = _run(checks.library_complete, ci_profile)
    assert not passed and "unicorns" in listed, listed


def test_split_check_fails_on_a_test_graph_without_a_target(ci_run, ci_profile, monkeypatch):
    real = hms.dataset.stage.load_dataset

    def load(profile, split):
        houses = real(profile, split)
        if split == "test":
            houses[0].target = None
        return houses

    monkeypatch.setattr(hms.dataset.stage, "load_dataset", load)
    passed, n, listed = _run(checks.split_rules, ci_profile)
    assert not passed and "test_00000" in listed, listed


def _flip(path):
    data = path.read_bytes()
    k = len(data) // 2
    path.write_bytes(data[:k] + bytes([data[k] ^ 0xFF]) + data[k + 1:])
    return data


@pytest.mark.parametrize("stage,pattern", [("objects", "*/visual.obj"), ("layouts", "shard-*.json"),
                                           ("placements", "shard-*.json"), ("renders", "*.npz"),
                                           ("dataset", "test_*.json"), ("search", "*.mcap")])
def test_files_check_fails_on_a_corrupt_file(ci_run, ci_profile, stage, pattern):

    check = {c.check_key.asset_key.to_user_string(): c for c in (*checks.FILE_CHECKS, search_files_intact)}[
        {"objects": "object_library", "layouts": "storage_layouts", "placements": "object_placements",
         "renders": "renders", "dataset": "dataset_split", "search": "search_episodes"}[stage]]
    victim = sorted(p for p in (ci_profile.paths.root / stage).rglob(pattern)
                    if not p.name.endswith((".files.json", ".stats.json")))[-1]
    original = _flip(victim)
    try:
        passed, n, listed = _run(check, ci_profile)
    finally:
        victim.write_bytes(original)
    assert not passed and n == 1 and str(victim) in listed, listed
    assert _run(check, ci_profile)[0]  # put back: passes again
