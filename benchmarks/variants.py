"""Model experiments of the reproduction study (issue 19) on a finished run's data.

    python benchmarks/variants.py EXPERIMENT [--summary-only]

An *experiment* (``EXPERIMENTS``) is a base profile (``study`` or ``paper``) with its models
replaced by the experiment's, each trained with several seeds side by side on the same data,
and its search cut to the rows the experiment asks about. It runs as its own profile,
``<base>_<experiment>`` (written to ``runs/study_profiles/``), with ``hms run``. A finished run's
generation (objects to dataset: ``runs/study_default``, the study's default setting, or
``runs/paper``) is copied first when the experiment has none: the generation
stages' digests do not depend on the models or the search, so ``hms run`` reuses them (it checks
every shard's record and regenerates what does not match). The summary, per model, is Table I's
container and object accuracy as the mean (min-max) of its seeds, and Table II's mean actions,
printed and written to ``runs/<base>_<experiment>_summary.md``; with ``--train-split``, also each
model scored the same way on the training split (the gap to the test split is what does not
carry over to the held-out descriptions).

Experiments:

- ``minilm`` (item 5, the MiniLM anomaly): is it the scale of the sentence vectors?
  all-MiniLM-L6-v2's vectors have unit length over 384 dimensions, so each component is about ten
  times smaller than a GloVe 50-d component (per-dimension standard deviation 0.046 against 0.43
  on ``paper``'s texts): through a default-initialised first layer, the text then moves a node's
  embedding about as much as the layer's bias does (a hypothesis this experiment tests). The
  no-image ablation (the text pathway without crops) with GloVe, and with MiniLM times 1, 4 (GloVe's
  mean vector length, 4.1) and 10 (GloVe's per-dimension spread); full HMS with MiniLM times 1 and
  10. If the scale is the cause, accuracy rises with it to GloVe's or beyond; if it is the
  dimension or the encoder, it does not move. With ``--train-split``, each model on the training
  split too: the gap is what does not carry over to the held-out descriptions.
- ``minilm_control``: the no-image ablation with the target named by its category (GloVe, MiniLM,
  MiniLM times 10), and MiniLM reading its classifier's category. Naming the target by its
  category takes the held-out descriptions out of the task: if MiniLM then scores as GloVe does,
  its label vectors serve the places as well, and what fails is carrying the training
  descriptions over to the held-out ones.
- ``inferred`` (item 6, an improved variant): HMS reading the category that the training targets'
  nearest-centroid text classifier reads in the description (``target_text: inferred_category``),
  with and without crops, beside HMS reading the description, on the study data.
- ``box_area`` (item 6, an improved variant): HMS and its no-image ablation with each object's
  box size and relative area on its shelf (``box_area: true``), what ``largest`` ranks by and the
  object ceiling reads, on the study data.
- ``variants`` on ``paper``: HMS (trained again in this run, so that Table II's ``hms`` column,
  each model row's own object policy, has its model), the improved variants without the image
  (``inferred_category``, with and without ``box_area``) and the text bound (``target_text:
  category``, HMS and its no-image ablation), with Table II's rows for them and for
  ``most_likely`` given and inferred.
- ``message_passing`` on ``paper``: the no-message-passing ablation with the target named by its
  category, beside HMS named the same way: does the claim that message passing lifts the
  container column hold, and by how much, once the description is out of the task?
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Experiment:
    base: str
    #: the finished run whose generation is copied (runs/<reuse>): the study profile's default
    #: setting runs as study_default (benchmarks/study.py)
    reuse: str
    #: row -> the model spec its seeds share
    models: dict[str, dict]
    seeds: tuple[int, ...]
    #: Table II's rows and columns (the rows may name models: the seed-0 name)
    rows: tuple[str, ...] = ("oracle",)
    columns: tuple[str, ...] = ("oracle",)


_NOIMG = {"variant": "no_object_image"}
EXPERIMENTS: dict[str, Experiment] = {
    "minilm": Experiment("study", "study_default", {
        "glove_noimg": _NOIMG,
        "minilm_noimg": {**_NOIMG, "text_encoder": "minilm"},
        "minilm_noimg_x4": {**_NOIMG, "text_encoder": "minilm", "text_scale": 4.0},
        "minilm_noimg_x10": {**_NOIMG, "text_encoder": "minilm", "text_scale": 10.0},
        "hms_minilm": {"variant": "hms", "text_encoder": "minilm"},
        "hms_minilm_x10": {"variant": "hms", "text_encoder": "minilm", "text_scale": 10.0},
    }, (0, 1, 2)),
    "minilm_control": Experiment("study", "study_default", {
        "glove_noimg_category": {**_NOIMG, "target_text": "category"},
        "minilm_noimg_category": {**_NOIMG, "text_encoder": "minilm", "target_text": "category"},
        "minilm_noimg_x10_category": {**_NOIMG, "text_encoder": "minilm", "text_scale": 10.0, "target_text": "category"},
        "minilm_noimg_inferred": {**_NOIMG, "text_encoder": "minilm", "target_text": "inferred_category"},
    }, (0, 1, 2)),
    "inferred": Experiment("study", "study_default", {
        "hms": {"variant": "hms"},
        "hms_inferred": {"variant": "hms", "target_text": "inferred_category"},
        "noimg_inferred": {**_NOIMG, "target_text": "inferred_category"},
    }, (0, 1, 2), rows=("oracle", "most_likely_inferred", "hms", "hms_inferred"), columns=("oracle", "largest", "hms")),
    "box_area": Experiment("study", "study_default", {
        "hms_box": {"variant": "hms", "box_area": True},
        "noimg_box": {**_NOIMG, "box_area": True},
        "noimg_inferred_box": {**_NOIMG, "target_text": "inferred_category", "box_area": True},
    }, (0, 1, 2), rows=("oracle", "hms_box"), columns=("oracle", "largest")),
    "variants": Experiment("paper", "paper", {
        "hms": {"variant": "hms"},
        "noimg_inferred": {**_NOIMG, "target_text": "inferred_category"},
        "noimg_inferred_box": {**_NOIMG, "target_text": "inferred_category", "box_area": True},
        "hms_category": {"variant": "hms", "target_text": "category"},
        "noimg_category": {**_NOIMG, "target_text": "category"},
    }, (0,), rows=("oracle", "most_likely", "most_likely_inferred", "hms", "noimg_inferred_box", "hms_category"),
        columns=("oracle", "largest", "hms")),
    "message_passing": Experiment("paper", "paper", {
        "hms_category": {"variant": "hms", "target_text": "category"},
        "nomp_category": {"variant": "no_message_passing", "target_text": "category"},
    }, (0,)),
}


def model_name(row: str, seed: int) -> str:
    return row if seed == 0 else f"{row}_seed{seed}"


def profile_name(experiment: str) -> str:
    return f"{EXPERIMENTS[experiment].base}_{experiment}"


def write_profile(experiment: str, out_dir: Path | None = None) -> Path:
    """The experiment's profile file, in ``out_dir`` (default ``runs/study_profiles``)."""
    e = EXPERIMENTS[experiment]
    data = yaml.safe_load((ROOT / "assets" / "profiles" / f"{e.base}.yaml").read_text())
    data["name"] = profile_name(experiment)
    data["description"] = f"benchmarks/variants.py {experiment}: {e.base} with the experiment's models"
    data.setdefault("training", {})["models"] = {model_name(row, s): {**spec, **({"seed": s} if s else {})}
                                                 for row, spec in e.models.items() for s in e.seeds}
    data["search"] = {**data.get("search", {}), "container_policies": list(e.rows), "object_policies": list(e.columns),
                      "log_pairs": ["oracle x oracle"], "examples": 0}
    out = (out_dir or ROOT / "runs" / "study_profiles") / f"{data['name']}.yaml"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def reuse_generation(experiment: str) -> None:
    """Copy the finished run's generation folders that the experiment's run lacks."""
    from hms.contents import GENERATION_FOLDERS

    reuse = EXPERIMENTS[experiment].reuse
    src, dst = ROOT / "runs" / reuse, ROOT / "runs" / profile_name(experiment)
    if not (src / "dataset").is_dir():
        print(f"variants: runs/{reuse}/dataset is missing: the experiment generates its own data", flush=True)
        return
    for folder in GENERATION_FOLDERS:
        if (src / folder).is_dir() and not (dst / folder).exists():
            shutil.copytree(src / folder, dst / folder)


def _seeds(values: list[float]) -> str:
    values = [v for v in values if v == v]
    if not values:
        return ""
    if len(values) == 1:
        return f"{values[0]:.1f}"
    return f"{sum(values) / len(values):.1f} ({min(values):.1f}-{max(values):.1f})"


def summary(experiment: str) -> str:
    import pandas as pd

    e = EXPERIMENTS[experiment]
    tables = ROOT / "runs" / profile_name(experiment) / "tables"
    t1 = pd.read_csv(tables / "table1.csv").set_index("row")
    t2 = pd.read_csv(tables / "table2.csv")
    ci = len(e.seeds) == 1  # one seed: its 95% interval instead of a spread
    lines = [f"### {profile_name(experiment)}", "",
             "Table I, accuracy %: " + ("95% CI" if ci else f"mean (min-max) of {len(e.seeds)} seeds"), "",
             "| model | spec | container | object |", "| --- | --- | ---: | ---: |"]
    for row, spec in e.models.items():
        names = [model_name(row, s) for s in e.seeds if model_name(row, s) in t1.index]
        if ci and names:
            r = t1.loc[names[0]]
            cells = [f"{r.container:.1f} ({r.container_ci95})" if r.container == r.container else "",
                     f"{r.object:.1f} ({r.object_ci95})" if r.object == r.object else ""]
        else:
            cells = [_seeds([float(t1.loc[n, col]) for n in names]) for col in ("container", "object")]
        what = ", ".join(f"{k}: {v}" for k, v in spec.items())
        lines.append(f"| {row} | {what} | {cells[0]} | {cells[1]} |")
    for row in t1.index:
        if row.startswith(("ceiling", "most_likely")):
            r = t1.loc[row]
            cells = [f"{v:.1f} ({c})" if v == v else "" for v, c in ((r.container, r.container_ci95), (r.object, r.object_ci95))]
            lines.append(f"| {row} | | {cells[0]} | {cells[1]} |")
    cols = [c for c in e.columns if c in set(t2["column"])]
    lines += ["", "Table II, mean actions (95% CI; a model row is its seed-0 model)",
              "", "| container \\ object | " + " | ".join(cols) + " |", "| --- |" + " ---: |" * len(cols)]
    for row in e.rows:
        cells = []
        for col in cols:
            got = t2[(t2.row == row) & (t2.column == col)]
            cells.append(f"{got.mean_actions.iloc[0]:.1f} ({got.ci_low.iloc[0]:.1f}-{got.ci_high.iloc[0]:.1f})" if len(got) else "")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def train_split_accuracy(experiment: str, draws: int = 3) -> dict[str, tuple[float, float]]:
    """model -> Table I's container and object accuracy (%) on the *training* split: ``draws``
    sampler draws of a training target per training graph, scored as Table I scores the test
    split. Beside the test split's numbers, the gap is how much of what a model learned holds
    for the held-out descriptions."""
    import torch

    from hms.learning.checkpoint import load_checkpoint
    from hms.learning.evaluate import model_scores, table1_accuracy
    from hms.learning.sampler import Sampler
    from hms.learning.train import prepare_data

    torch.set_num_threads(1)
    e = EXPERIMENTS[experiment]
    run = ROOT / "runs" / profile_name(experiment)
    out, prepared = {}, {}
    for row in e.models:
        for s in e.seeds:
            name = model_name(row, s)
            model = load_checkpoint(run / "models" / f"{name}.pt").model.eval()
            key = (model.config.text_encoder, model.config.uses_images, model.config.target_text)
            if key not in prepared:
                prepared[key] = prepare_data(run / "dataset", model.config, run / "features")
            graphs = prepared[key].train
            samples = Sampler(graphs, "train", 0).evaluation(draws)
            t = table1_accuracy(samples, model_scores(model, graphs, samples), 0.5, 0, 200)
            out[name] = (100 * t.container.value, 100 * t.object.value)
            print(f"variants: {name}: training split {out[name][0]:.1f} / {out[name][1]:.1f}", flush=True)
    return out


def train_split_summary(experiment: str) -> str:
    e = EXPERIMENTS[experiment]
    acc = train_split_accuracy(experiment)
    lines = [f"Table I's protocol on the training split ({profile_name(experiment)}; 3 draws of a training target "
             "per training graph): mean (min-max) of the seeds", "",
             "| model | container % | object % |", "| --- | ---: | ---: |"]
    for row in e.models:
        names = [model_name(row, s) for s in e.seeds]
        lines.append(f"| {row} | {_seeds([acc[n][0] for n in names])} | {_seeds([acc[n][1] for n in names])} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiment", help="one of: " + ", ".join(EXPERIMENTS))
    ap.add_argument("--summary-only", action="store_true", help="summarise the finished run, run nothing")
    ap.add_argument("--train-split", action="store_true",
                    help="also score every model on the training split (the generalisation gap)")
    args = ap.parse_args()
    if args.experiment not in EXPERIMENTS:
        print(f"variants: unknown experiment {args.experiment!r}; choose from {', '.join(EXPERIMENTS)}", file=sys.stderr)
        sys.exit(2)
    name = profile_name(args.experiment)
    if not args.summary_only:
        profile = write_profile(args.experiment)
        reuse_generation(args.experiment)
        t0 = time.time()
        proc = subprocess.run([str(Path(sys.executable).with_name("hms")), "run", "--profile", str(profile)], cwd=ROOT)
        if proc.returncode != 0:
            sys.exit(f"variants: hms run --profile {profile} failed (exit {proc.returncode})")
        print(f"variants: {name}: {(time.time() - t0) / 60:.1f} min", flush=True)
    elif not (ROOT / "runs" / name / "tables" / "table1.csv").exists():
        print(f"variants: runs/{name}/tables/table1.csv is missing: run the experiment first (without --summary-only)",
              file=sys.stderr)
        sys.exit(2)
    text = summary(args.experiment)
    if args.train_split:
        text += "\n\n" + train_split_summary(args.experiment)
    (ROOT / "runs" / f"{name}_summary.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
