"""Table I's container column split by level: rooms, containers, shelves (issue 19, item 7).

    python benchmarks/levels.py --profile paper [--models hms,hms_no_message_passing]

Table I's container column pools the sampled rooms, containers and shelves. What message passing
can bring differs by level, read from the architecture (``hms.learning.model``): a room's final
vector averages messages from its containers (their labels and volumes: information it lacks
alone); a shelf's from its objects (their labels, boxes and crops); a container's from its
shelves, whose inputs are all the word "shelf" and no volume, so that its messages are the same
function of the container's own vector whatever the shelves. If message passing helps by the
information the children carry, the gain of ``hms`` over ``hms_no_message_passing`` is at rooms
and shelves, not at containers; a gain as large at containers says it is capacity (a second
non-linear map of the node's own vector), not information.

Each model of a finished run is scored on its test split with Table I's own pairs (the
profile's schedule's draws and evaluation seed), and the accuracy is given per level with a 95%
bootstrap interval over test graphs. Printed as Markdown.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def level_accuracy(profile_name: str, models: list[str]) -> str:
    import torch

    from hms.learning.checkpoint import load_checkpoint
    from hms.learning.evaluate import bootstrap_accuracy, evaluation_samples, model_scores
    from hms.learning.features import CONTAINER, ROOM, SHELF
    from hms.learning.stage import _train_config
    from hms.learning.train import prepare_data
    from hms.profiles import load_profile

    torch.set_num_threads(1)
    profile = load_profile(profile_name)
    tc = _train_config(profile)
    root = profile.paths.root
    levels = {ROOM: "rooms", CONTAINER: "containers", SHELF: "shelves"}
    lines = [f"Table I's container column by level ({profile.name}, {tc.eval_draws} draws per test graph; "
             "% with the 95% interval over test graphs)", "",
             "| model | " + " | ".join(levels.values()) + " | all |", "| --- |" + " ---: |" * (len(levels) + 1)]
    prepared = {}
    for name in models:
        path = profile.paths.models / f"{name}.pt"
        if not path.exists():
            sys.exit(f"levels: {path} is missing: train the model first (hms run --profile {profile.name})")
        model = load_checkpoint(path).model.eval()
        key = (model.config.text_encoder, model.config.uses_images, model.config.target_text)
        if key not in prepared:
            prepared[key] = prepare_data(root / "dataset", model.config, root / "features")
        graphs = prepared[key].test
        samples = evaluation_samples(graphs, tc.eval_seed, tc.eval_draws)
        scores = model_scores(model, graphs, samples)
        order = {g: k for k, g in enumerate(sorted({s.graph for s in samples}))}
        counts = np.zeros((len(order), len(levels) + 1, 2))  # graph, level (last: all), (correct, total)
        for s, sc in zip(samples, scores, strict=True):
            level = graphs[s.graph].place_level[s.places]
            right = (sc.places > 0.5) == (s.place_labels > 0.5)
            for j, lv in enumerate(levels):
                counts[order[s.graph], j] += (right[level == lv].sum(), (level == lv).sum())
            counts[order[s.graph], -1] += (right.sum(), len(right))
        cells = []
        for j in range(len(levels) + 1):
            a = bootstrap_accuracy(counts[:, j, 0], counts[:, j, 1], tc.eval_seed, tc.bootstrap)
            cells.append(f"{100 * a.value:.1f} ({100 * a.low:.1f}-{100 * a.high:.1f})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        print(f"levels: {name} done", file=sys.stderr, flush=True)
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="paper", help="a profile whose run has finished (default paper)")
    ap.add_argument("--models", default="hms,hms_no_message_passing", help="comma-separated model names of the run")
    args = ap.parse_args()
    print(level_accuracy(args.profile, [m for m in args.models.split(",") if m]))


if __name__ == "__main__":
    main()
