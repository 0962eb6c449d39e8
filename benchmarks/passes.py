"""Where a policy pair's actions go: one pass against several, and the search with no give-up.

    python benchmarks/passes.py --profile paper --pair "oracle x hms" [--no-give-up] [--object-model M]

Table II's cell is a mean over test graphs, and a search that gives a shelf up ends its pass
(:mod:`hms.search.procedure`): its skip thresholds drop to the scores it skipped and the next
pass starts from the rooms again. With the ``oracle`` row every place off the target's path
scores 0.0, so one pass that ends without the target drops the room, container and shelf
thresholds to 0.0 and the next pass may visit every place of the house. This script measures
how much of a cell that is, from the finished run's search shards (each episode's steps):

- the episodes split by their number of passes: share, mean actions;
- for an ``oracle`` row, each episode's actions off the target's path (places the oracle scores
  0.0, and removals on their shelves) against those on it;
- with ``--no-give-up``, the same pair run again in process on the same test graphs with the
  learned object policy's threshold off (it removes its best-scoring object until the shelf is
  empty, as ``largest`` does): if giving the shelf up is what the cell pays for, the mean falls
  to the one-pass episodes' level;
- with ``--object-model M``, the pair run again with the learned object policy reading the
  trained model ``M`` (e.g. one told the target's category), with and (``--no-give-up``)
  without its threshold.

Printed as Markdown: the mean actions with the 95% bootstrap interval over test graphs, as in
Table II.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def _off_path(steps: list) -> tuple[int, int]:
    """(actions on the oracle's path, actions off it) of one ``oracle`` row episode: a place
    action is off the path where the oracle scored it 0.0, a removal where its shelf was."""
    on = off = 0
    shelf_on_path = True
    for kind, _node, _label, score in steps:
        if kind == "remove_object":
            on, off = (on + 1, off) if shelf_on_path else (on, off + 1)
            continue
        if kind == "look_shelf":
            shelf_on_path = score > 0.5
        on, off = (on + 1, off) if score > 0.5 else (on, off + 1)
    return on, off


def _cell(values: np.ndarray, seed: int = 0, resamples: int = 1000) -> str:
    from hms.search.table2 import bootstrap_mean

    if len(values) == 0:
        return "-"
    lo, hi = bootstrap_mean(values, seed, resamples)
    return f"{values.mean():.2f} ({lo:.2f}-{hi:.2f})"


def rerun(profile, row: str, column: str, object_model: str | None, give_up: bool) -> tuple[np.ndarray, np.ndarray]:
    """The pair run again in process on every test graph (one torch thread, the shard worker's
    seeds): its action and pass counts. ``object_model``: the trained model the learned object
    policy reads instead of the run's; ``give_up`` False: its threshold off."""
    import torch

    from hms.core.io import read_json
    from hms.search.env import HouseData, SearchEnv
    from hms.search.evaluate import _resources, _test_rows, plan_pairs
    from hms.search.policies import EpisodePolicies
    from hms.search.procedure import run_search
    from hms.world.scene_graph import House

    torch.set_num_threads(1)
    plan = plan_pairs(profile)
    models = tuple(sorted(set(plan.models()) | ({object_model} if object_model else set())))
    missing = [m for m in models if not (profile.paths.models / f"{m}.pt").exists()]
    if missing:
        sys.exit(f"passes: {profile.paths.models / (missing[0] + '.pt')} is missing: --object-model names a model "
                 f"the run of {profile.name} trained")
    stamp = tuple((m, (profile.paths.models / f"{m}.pt").stat().st_mtime_ns) for m in models)
    res = _resources(profile.source, models, tuple(plan.encoders(profile)), stamp)
    cfg = profile.search
    ri, ci = plan.rows.index(row), plan.columns.index(column)
    out = []
    rows = _test_rows(profile)
    for k, r in enumerate(rows):
        house = House.from_dict(read_json(profile.paths.dataset / "test" / r["file"]))
        data = HouseData(house, profile.paths.dataset, profile.detector.min_visible,
                         profile.detector.occluder_min_fraction)
        env = SearchEnv(data, profile.render.crop_size, profile.render.crop_scale)
        pol = EpisodePolicies(row, column, env, res, np.random.default_rng([cfg.seed, house.index, ri, ci]))
        if object_model:
            pol.object_model = object_model
        pol.thresholded = pol.thresholded and give_up
        result = run_search(env, pol, cfg.initial_threshold, cfg.max_actions)
        out.append((result.n_actions, result.passes))
        if (k + 1) % 100 == 0:
            print(f"passes: {k + 1}/{len(rows)} episodes", file=sys.stderr, flush=True)
    a = np.array(out, dtype=float)
    return a[:, 0], a[:, 1]


def report(profile_name: str, pair: str, no_give_up: bool, object_model: str | None) -> str:
    import pandas as pd

    from hms.core.io import read_json
    from hms.profiles import load_profile

    row, _, column = (p.strip() for p in pair.partition(" x "))
    profile = load_profile(profile_name)
    # the shard files as the run wrote them (not checked against today's digests: a search run
    # before a change to another pair's inputs still holds this pair's episodes)
    shards = sorted(profile.paths.search.glob("shard-*[0-9].json"))
    if not shards:
        sys.exit(f"passes: no search shards under {profile.paths.search}: run the search first "
                 f"(hms run --profile {profile.name})")
    df = pd.DataFrame([e for s in shards for e in read_json(s)["episodes"]])
    ep = df[(df.row == row) & (df.column == column)].sort_values("index")
    if ep.empty:
        sys.exit(f"passes: the run of {profile.name} has no episodes of {pair!r} (search.container_policies "
                 "and search.object_policies name the pairs)")
    actions = ep.actions.to_numpy(dtype=float)
    one = ep.passes.to_numpy() == 1
    lines = [f"{pair} on {profile.name} ({len(ep)} test graphs): mean actions (95% bootstrap interval)", "",
             "| episodes | share % | mean actions |", "| --- | ---: | ---: |",
             f"| all | 100.0 | {_cell(actions)} |",
             f"| one pass | {100 * one.mean():.1f} | {_cell(actions[one])} |",
             f"| more than one pass | {100 * (~one).mean():.1f} | {_cell(actions[~one])} |"]
    if row == "oracle":
        split = np.array([_off_path(s) for s in ep.steps])
        lines += ["", "Actions on and off the target's path (the oracle row scores every other place 0.0):", "",
                  "| episodes | on the path | off the path |", "| --- | ---: | ---: |"]
        for name, mask in (("all", np.ones_like(one)), ("one pass", one), ("more than one pass", ~one)):
            lines.append(f"| {name} | {_cell(split[mask, 0].astype(float))} | {_cell(split[mask, 1].astype(float))} |")
    runs = ([(object_model, True)] if object_model else []) + ([(object_model, False)] if no_give_up else [])
    if runs:
        from hms.core.names import OBJECT_POLICY_MODEL

        lines += ["", "The same pair run again (in process, the same test graphs and seeds):", "",
                  "| object policy's model | gives a shelf up | mean actions | more than one pass % |",
                  "| --- | --- | ---: | ---: |"]
        for model, give_up in runs:
            a, passes = rerun(profile, row, column, model, give_up)
            name = model or (row if row in profile.training.models else OBJECT_POLICY_MODEL.get(column, column))
            lines.append(f"| {name} | {'yes' if give_up else 'no'} | {_cell(a)} | {100 * (passes > 1).mean():.1f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="paper", help="a profile whose run has finished (default paper)")
    ap.add_argument("--pair", default="oracle x hms", help="'row x column' of the run's Table II")
    ap.add_argument("--no-give-up", action="store_true",
                    help="also run the pair again with the learned object policy's threshold off")
    ap.add_argument("--object-model", default=None,
                    help="also run the pair again with the learned object policy reading this trained model")
    args = ap.parse_args()
    print(report(args.profile, args.pair, args.no_give_up, args.object_model))


if __name__ == "__main__":
    main()
