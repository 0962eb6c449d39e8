"""The search stage on the ci data (issue 11): every policy pair on every test graph, episodes
that replay in the environment, Table II recomputed from the episodes, the oracle row as the
lower bound, determinism across shard sizes and worker counts, and the tables' files."""

from __future__ import annotations

import math

import pytest

from tests.conftest import copy_tree


def _key(e: dict) -> tuple:
    return e["house"], e["row"], e["column"]


@pytest.fixture(scope="module")
def episodes(ci_run, ci_profile):
    from hms.search.evaluate import load_episodes

    return load_episodes(ci_profile)


@pytest.fixture(scope="module")
def test_houses(ci_run, ci_profile):
    from hms.core.io import read_json
    from hms.core.paths import profile_dir
    from hms.world.scene_graph import House

    root = profile_dir("ci") / "dataset"
    return [House.from_dict(read_json(root / "test" / r["file"])) for r in read_json(root / "index.json")["test"]]


@pytest.fixture(scope="module")
def table2_csv(ci_run, ci_profile):
    import pandas as pd

    from hms.core.paths import profile_dir

    return pd.read_csv(profile_dir("ci") / "tables" / "table2.csv")


def test_every_pair_has_one_episode_per_test_graph(episodes, test_houses, ci_profile):
    from hms.search.evaluate import plan_pairs

    plan = plan_pairs(ci_profile)
    assert plan.skipped == ()  # ci trains every model a row or column needs
    assert "hms_frozen_efficientnet" in plan.rows and "sentence_similarity" in plan.rows
    houses = sorted(h.id for h in test_houses)
    assert len(houses) == ci_profile.generation.test_graphs
    got = sorted(zip(episodes["row"], episodes["column"], episodes["house"]))
    assert got == sorted((r, c, h) for r, c in plan.pairs for h in houses)  # each once, nothing else
    assert len(episodes) == len(plan.pairs) * len(houses)
    targets = {h.id: h.target for h in test_houses}
    assert all(targets[h] == t for h, t in zip(episodes["house"], episodes["target"]))


def test_every_episode_found_its_target_within_the_bound(episodes, ci_profile):
    assert episodes["found"].all() and not episodes["bound_hit"].any()
    assert (episodes["actions"] <= ci_profile.search.max_actions).all()
    for e in episodes.to_dict("records"):
        assert sum(e["counts"].values()) == e["actions"] == len(e["steps"]), _key(e)
        assert {k: sum(1 for s in e["steps"] if s[0] == k) for k in e["counts"]} == e["counts"]
        assert e["steps"][-1][0] in ("look_shelf", "remove_object")  # found by a look or a removal
        assert all(isinstance(s[3], float) and math.isfinite(s[3]) for s in e["steps"]), _key(e)  # every score


def test_episodes_replay_in_the_environment(episodes, test_houses, ci_profile):
    """Every recorded step is a valid action of a fresh environment on the real layers, and the
    replay ends where the episode did: found, with the same count."""
    from hms.core.paths import profile_dir
    from hms.search.env import HouseData, SearchEnv

    det = ci_profile.detector
    data = {h.id: HouseData(h, profile_dir("ci") / "dataset", det.min_visible, det.occluder_min_fraction)
            for h in test_houses}
    for e in episodes.to_dict("records"):
        env = SearchEnv(data[e["house"]], ci_profile.render.crop_size, ci_profile.render.crop_scale)
        for kind, node, label, score in e["steps"]:
            assert not env.found, _key(e)
            getattr(env, kind)(node, score)
            assert env.actions[-1].label == label
        assert env.found == e["found"] and env.n_actions == e["actions"], _key(e)


def test_the_oracle_pair_takes_room_container_shelf_and_the_stored_removals(episodes, test_houses):
    by = {(e["house"], e["row"], e["column"]): e for e in episodes.to_dict("records")}
    for h in test_houses:
        target = next(o for o in h.objects() if o.id == h.target)
        e = by[(h.id, "oracle", "oracle")]
        assert e["actions"] == 3 + len(target.removals)
        assert [s[0] for s in e["steps"]] == ["enter_room", "open_container", "look_shelf"] + \
            ["remove_object"] * len(target.removals)
        assert [s[1] for s in e["steps"][3:]] == target.removals
        # the lower bound of every pair on the same house
        others = [x["actions"] for k, x in by.items() if k[0] == h.id]
        assert min(others) == e["actions"]


def test_table2_csv_means_are_the_episodes_means(table2_csv, episodes, ci_profile):
    from hms.search.evaluate import plan_pairs
    from hms.search.table2 import paper_table2

    plan = plan_pairs(ci_profile)
    t = table2_csv
    assert list(zip(t["row"], t["column"])) == plan.pairs
    paper = paper_table2()
    for r in t.to_dict("records"):
        e = episodes[(episodes["row"] == r["row"]) & (episodes["column"] == r["column"])]
        assert r["episodes"] == len(e) == ci_profile.generation.test_graphs
        assert r["mean_actions"] == pytest.approx(e["actions"].mean())
        assert r["median_actions"] == pytest.approx(e["actions"].median())
        assert r["success_rate"] == pytest.approx(e["found"].mean())
        assert r["bound_hits"] == int(e["bound_hit"].sum())
        assert r["mean_removals"] == pytest.approx(sum(c["remove_object"] for c in e["counts"]) / len(e))
        assert r["mean_shelves_looked"] == pytest.approx(sum(c["look_shelf"] for c in e["counts"]) / len(e))
        assert e["actions"].min() <= r["ci_low"] <= r["mean_actions"] <= r["ci_high"] <= e["actions"].max()
        if (r["row"], r["column"]) in paper:
            assert r["in_paper"] and r["paper"] == pytest.approx(paper[(r["row"], r["column"])])
        else:
            assert not r["in_paper"]
    assert t["in_paper"].sum() == 30  # the paper's 5 x 6


def test_the_oracle_row_is_the_lower_bound_in_every_column(table2_csv):
    t = table2_csv
    for column, g in t.groupby("column"):
        oracle = float(g.loc[g["row"] == "oracle", "mean_actions"].iloc[0])
        assert (g["mean_actions"] >= oracle).all(), (column, g[["row", "mean_actions"]].to_dict("records"))


def test_the_evaluation_does_not_depend_on_shard_size_or_workers(ci_run, ci_profile, profile_file, tmp_path,
                                                                 monkeypatch, episodes):
    """The ci evaluation (1 shard of 2 houses, 2 workers) rerun at 1 house a shard on 1 worker:
    the same episodes, every score and step; a second rerun reuses every shard."""
    from hms.core.paths import profile_dir
    from hms.profiles import load_profile
    from hms.search.evaluate import load_episodes, run_evaluation, search_shards

    runs = tmp_path / "runs"
    for part in ("dataset", "features", "models", "renders/test"):
        copy_tree(profile_dir("ci") / part, runs / "ci" / part)
    monkeypatch.setenv("HMS_RUNS", str(runs))

    def edit(d):
        d["workers"] = 1
        d.setdefault("search", {})["houses_per_shard"] = 1

    profile = load_profile(profile_file(name="ci", edit=edit))
    assert len(search_shards(profile)) == ci_profile.generation.test_graphs
    res = run_evaluation(profile)
    assert len(res.ran) == ci_profile.generation.test_graphs and res.stats["episodes"] == len(episodes)
    again = load_episodes(profile)
    a = sorted(episodes.to_dict("records"), key=_key)
    b = sorted(again.to_dict("records"), key=_key)
    assert [_key(e) for e in a] == [_key(e) for e in b]
    diff = [_key(x) for x, y in zip(a, b) if x != y]
    assert diff == []
    assert sorted(p.name for p in (runs / "ci" / "search" / "figures").glob("example_*.png")) == \
        sorted(p.name for p in (profile_dir("ci") / "search" / "figures").glob("example_*.png"))
    rerun = run_evaluation(profile)  # resumable: nothing to do
    assert rerun.ran == [] and len(rerun.reused) == ci_profile.generation.test_graphs


def test_the_tables_files_exist_and_are_valid(ci_run, ci_profile, test_houses):
    from PIL import Image

    from hms.core.paths import profile_dir
    from hms.search.evaluate import plan_pairs

    root = profile_dir("ci")
    d = root / "tables"
    plan = plan_pairs(ci_profile)
    md = (d / "table2.md").read_text()
    assert md.startswith("# Table II (ci)")
    header = next(line for line in md.splitlines() if line.startswith("| container"))
    assert [c.strip() for c in header.strip("|").split("|")][1:] == list(plan.columns)
    for row in plan.rows:
        assert any(line.startswith(f"| {row} |") for line in md.splitlines()), row
    tex = (d / "table2.tex").read_text()
    assert "\\begin{tabular}" in tex and "\\end{tabular}" in tex and "tab:table2" in tex
    body = tex.split("\\midrule", 1)[1]
    assert [line.split(" & ")[0] for line in body.splitlines() if " & " in line] == \
        [r.replace("_", "\\_") if "\\_" in tex else r for r in plan.rows]
    both = (d / "tables.md").read_text()
    assert "Table I" in both and "Table II" in both
    assert all(f"| {row} |" in both for row in plan.rows)
    for p in [d / "figure4.png", *(root / "search" / "figures").glob("example_*.png")]:
        with Image.open(p) as im:
            im.verify()
        with Image.open(p) as im:
            assert im.format == "PNG" and im.size[0] > 100 and im.size[1] > 100, p
    examples = sorted(p.name for p in (root / "search" / "figures").glob("example_*.png"))
    want = sorted(f"example_{h.id}.png" for h in test_houses if h.index < ci_profile.search.examples)
    assert examples == want and want


def test_tables_tex_escape_latex_special_characters(ci_run):
    import re

    from hms.core.paths import profile_dir

    for name in ("table2.tex", "table1.tex"):
        tex = (profile_dir("ci") / "tables" / name).read_text()
        body = tex.split("\\begin{tabular}", 1)[1]
        assert re.findall(r"(?<!\\)[_%&#$]", body.replace(" & ", " ")) == [], name


def test_the_assets_metadata_holds_the_tables(ci_run, ci_profile, episodes):
    from hms.search.evaluate import plan_pairs

    plan = plan_pairs(ci_profile)
    (s,) = ci_run.asset_materializations_for_node("search_episodes")
    assert s.metadata["episodes"].value == len(episodes) == len(plan.pairs) * ci_profile.generation.test_graphs
    assert s.metadata["found"].value == len(episodes) and s.metadata["bound_hits"].value == 0
    (t2,) = ci_run.asset_materializations_for_node("table2")
    assert t2.metadata["pairs"].value == len(plan.pairs)
    assert "| container \\ object |" in t2.metadata["table2"].value
    (pt,) = ci_run.asset_materializations_for_node("paper_tables")
    assert pt.metadata["table2"].value == t2.metadata["table2"].value
    assert pt.metadata["table1"].value


def test_hms_tables_prints_both_tables(ci_run, capsys):
    from pipeline.cli import main

    assert main(["tables", "--profile", "ci"]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "Table II" in out
    assert "| oracle |" in out and "| container \\ object |" in out


def test_carried_thresholds_start_each_episode_where_the_pairs_last_one_ended(ci_run, ci_profile, profile_file,
                                                                              tmp_path, monkeypatch, episodes):
    """``search.thresholds: carried`` (the authors' eval_search.py): one shard per pair, its
    episodes in the test split's order, each starting at the thresholds the pair's previous
    episode ended with; the first at ``initial_threshold``."""
    from hms.core.paths import profile_dir
    from hms.profiles import load_profile
    from hms.search.evaluate import load_episodes, plan_pairs, run_evaluation, search_shards

    runs = tmp_path / "runs"
    for part in ("dataset", "features", "models", "renders/test"):
        copy_tree(profile_dir("ci") / part, runs / "ci" / part)
    monkeypatch.setenv("HMS_RUNS", str(runs))
    profile = load_profile(profile_file(name="ci", edit=lambda d: d.setdefault("search", {}).update(
        thresholds="carried", log_pairs=[])))
    plan = plan_pairs(profile)
    assert len(search_shards(profile)) == len(plan.pairs)
    run_evaluation(profile)
    carried = load_episodes(profile)
    assert len(carried) == len(episodes) and carried["index"].nunique() >= 2
    lowered = 0
    for (row, col), g in carried.groupby(["row", "column"], sort=False):
        chain = g.sort_values("index").to_dict("records")
        assert chain[0]["thresholds"]["start"] == [profile.search.initial_threshold] * 4
        for before, after in zip(chain, chain[1:]):
            assert after["thresholds"]["start"] == before["thresholds"]["end"], (row, col)
        lowered += chain[0]["thresholds"]["end"] != chain[0]["thresholds"]["start"]
    assert lowered > 0  # some pair lowered a threshold in its first episode: the carry is visible
    # the first house's episodes are the per-episode search's; the second's start elsewhere
    first = carried[carried["index"] == carried["index"].min()]
    base = episodes.set_index(["house", "row", "column"])
    for e in first.to_dict("records"):
        assert e["steps"] == base.loc[(e["house"], e["row"], e["column"]), "steps"]
