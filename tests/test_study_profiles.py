"""The reproduction study's profiles (``benchmarks/study.py`` settings and ``benchmarks/variants.py``
experiments): each one a valid profile whose search runs every row and column it asks for, so that
no experiment loses a pair to a model it does not train (``plan_pairs`` leaves such pairs out)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


variants = _script("variants")
study = _script("study")


@pytest.mark.parametrize("experiment", sorted(variants.EXPERIMENTS))
def test_each_experiment_is_a_profile_that_runs_every_pair_it_asks_for(experiment, tmp_path):
    from hms.profiles import load_profile
    from hms.search.evaluate import plan_pairs

    e = variants.EXPERIMENTS[experiment]
    profile = load_profile(str(variants.write_profile(experiment, tmp_path)))
    assert profile.name == variants.profile_name(experiment)
    assert set(profile.training.models) == {variants.model_name(r, s) for r in e.models for s in e.seeds}
    plan = plan_pairs(profile)
    assert plan.rows == e.rows and plan.columns == e.columns, plan.skipped
    for row, spec in e.models.items():  # every seed trains the row's spec, on its own seed
        for s in e.seeds:
            got = profile.training.models[variants.model_name(row, s)]
            assert {k: getattr(got, k) for k in spec} == spec and got.seed == (s or None)


@pytest.mark.parametrize("base", study.BASES)
@pytest.mark.parametrize("setting", sorted(study.SETTINGS))
def test_each_study_setting_is_a_profile_with_its_options(setting, base, tmp_path):
    from hms.profiles import load_profile

    profile = load_profile(str(study.setting_profile(setting, tmp_path, base)))
    assert profile.name == f"{base}_{setting}"
    if base == "paper":  # the paper's sizes and schedule, the study's learned rows with one seed
        paper = load_profile("paper")
        assert profile.generation.train_graphs == paper.generation.train_graphs
        assert profile.training.schedule == paper.training.schedule
        assert set(profile.training.models) == set(study.SEEDS)
    data = profile.model_dump()
    for key, value in study.SETTINGS[setting].items():
        *path, last = key.split(".")
        nodes = [data]
        for part in path:
            nodes = [n[k] for n in nodes for k in (n if part == "*" else [part])]
        assert nodes and all(n[last] == value for n in nodes), key
    assert plan_rows_complete(profile)


def plan_rows_complete(profile) -> bool:
    from hms.search.evaluate import plan_pairs

    plan = plan_pairs(profile)
    return not plan.skipped


def test_an_experiment_that_asks_for_a_column_whose_model_it_does_not_train_is_caught(tmp_path, monkeypatch):
    """The check above can fail: the hms column without a model named hms is left out."""
    from hms.profiles import load_profile
    from hms.search.evaluate import plan_pairs

    bad = variants.Experiment("study", "study_default", {"hms_box": {"variant": "hms", "box_area": True}}, (0,),
                              rows=("oracle",), columns=("oracle", "hms"))
    monkeypatch.setitem(variants.EXPERIMENTS, "bad", bad)
    plan = plan_pairs(load_profile(str(variants.write_profile("bad", tmp_path))))
    assert plan.columns == ("oracle",) and plan.skipped


def test_the_levels_split_adds_up_to_table1s_container_column(ci_run, ci_profile):
    """``benchmarks/levels.py`` scores Table I's own pairs: its ``all`` column is the model's
    Table I container accuracy, and the levels' node counts add up to it."""
    import json
    import re

    levels = _script("levels")
    table = levels.level_accuracy("ci", ["hms", "hms_no_message_passing"])
    for name in ("hms", "hms_no_message_passing"):
        row = next(line for line in table.splitlines() if line.startswith(f"| {name} |"))
        cells = [float(m) for m in re.findall(r"\| (\d+\.\d) \(", row)]
        assert len(cells) == 4
        want = json.loads((ci_profile.paths.models / f"{name}.json").read_text())["table1"]["container"]["value"]
        assert cells[-1] == round(100 * want, 1), (name, row)


def test_the_passes_script_reruns_the_search_it_splits(ci_run, ci_profile):
    """``benchmarks/passes.py`` run again in process gives the shards' own action counts
    (the same pair, graphs and seeds); an oracle row's first pass stays on the target's path; with
    the object threshold off, the oracle row never needs a second pass."""
    import numpy as np
    import pandas as pd

    from hms.core.io import read_json

    passes = _script("passes")
    shards = sorted(ci_profile.paths.search.glob("shard-*[0-9].json"))
    df = pd.DataFrame([e for s in shards for e in read_json(s)["episodes"]])
    ep = df[(df.row == "oracle") & (df.column == "hms")].sort_values("index")
    assert len(ep) == ci_profile.generation.test_graphs
    actions, n_passes = passes.rerun(ci_profile, "oracle", "hms", None, give_up=True)
    assert actions.tolist() == ep.actions.tolist() and n_passes.tolist() == ep.passes.tolist()
    for steps, n, p in zip(ep.steps, ep.actions, ep.passes, strict=True):
        on, off = passes._off_path(steps)
        assert on + off == n and (p > 1 or off == 0)
    # a pass that ends off the path: the split counts the place and the removals on its shelf
    steps = [["enter_room", "r0", "kitchen", 1.0], ["open_container", "r0/c0", "cabinet", 1.0],
             ["look_shelf", "r0/c0/s0", "shelf", 1.0], ["remove_object", "o1", "cup", 0.05],
             ["enter_room", "r1", "bathroom", 0.0], ["open_container", "r1/c1", "sink", 0.0],
             ["look_shelf", "r1/c1/s1", "shelf", 0.0], ["remove_object", "o2", "soap", 0.9]]
    assert passes._off_path(steps) == (4, 4)
    actions, n_passes = passes.rerun(ci_profile, "oracle", "hms", None, give_up=False)
    assert (n_passes == 1).all() and np.isfinite(actions).all()
    # a threshold of 1.0 gives every shelf up at once: more than one pass in every episode,
    # unless the give-up is off (the rerun's switch does switch it off)
    strict = ci_profile.model_copy(update={"search": ci_profile.search.model_copy(update={"initial_threshold": 1.0})})
    assert (passes.rerun(strict, "oracle", "hms", None, give_up=True)[1] > 1).all()
    assert (passes.rerun(strict, "oracle", "hms", None, give_up=False)[1] == 1).all()
    assert "| all | 100.0 |" in passes.report("ci", "oracle x hms", no_give_up=False, object_model=None)
