"""The training stage and Table I as plain functions (the Dagster assets call these).

Files (under ``runs/<profile>/``):
    models/<name>.pt        the checkpoint of each model of ``training.models``
    models/<name>.json      its record: model and training config, data fingerprint, Table I row
                            (container and object accuracy with 95% CIs), final loss
    models/<name>.stats.json  what is not reproducible: the MLflow run id and the timings
    models/<name>.files.json  the sha256 of ``<name>.json`` and ``<name>.pt`` and the digest of
                            what they were made from (config, schedule, data fingerprint)
    features/<cache>.npz    text vectors per encoder, pooled crop features of frozen backbones,
                            each with its ``<cache>.files.json``
    features/crops_<split>.npy  every start crop of the split, read by rows by the image models'
                            processes (:mod:`hms.learning.crops`), with its ``.files.json``
    mlflow/                 the MLflow store (``mlflow.db``, artifacts), one run per training
    tables/table1.{csv,md,tex}  and ``table1.files.json``

Every file but the stats and MLflow's store has the same bytes on every run of the same profile
and seed (training is deterministic, :mod:`hms.learning.train`). A model is trained again only
when one of its files is missing or has other bytes than its record lists, or it was made from
other inputs (another model or training config, another version of the dataset); trained again,
it gets the same bytes, so nothing downstream reruns. An interrupted training resumes from its
last epoch (``<name>.resume.pt``, :func:`hms.learning.train.train_model`). Every reader checks
what it loads against its record and names a damaged file. The non-learned baselines are scored
on exactly the sampler's test pairs that the models are.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable

from hms.core.config import Profile
from hms.core.io import atomic_write_text, read_record
from hms.core.shards import (
    file_digest,
    record_files,
    record_path,
    require_intact,
    stats_path,
    verify_record,
    write_record,
)

#: Table I rows in the paper's order, then the rows beyond it; (row, how it is scored, paper key)
PAPER_ROWS = (
    ("word_vector_similarity", "baseline", "word_vector_similarity"),
    ("nearest", "baseline", "nearest"),
    ("largest", "baseline", "largest"),
    ("most_likely", "baseline", "most_likely"),
    ("hms_context_vector", "model", "hms_context_vector"),
    ("hms_no_message_passing", "model", "hms_no_message_passing"),
    ("hms_no_object_label", "model", "hms_no_object_label"),
    ("hms_no_object_image", "model", "hms_no_object_image"),
    ("hms", "model", "hms"),
)
EXTRA_BASELINES = ("most_likely_by_type",)


def mlflow_uri(profile: Profile) -> str:
    """The profile's MLflow store: SQLite under ``runs/<profile>/mlflow/`` (artifacts beside it)."""
    d = profile.paths.mlflow
    d.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{d / 'mlflow.db'}"


def dataset_dir(profile: Profile) -> Path:
    return profile.paths.dataset


#: the fields of a model's record that are not reproducible (run id, timings): kept apart in
#: ``<name>.stats.json`` so that the record itself has the same bytes whenever the weights do
STATS_FIELDS = ("run_id", "train_seconds", "graphs_per_s", "crops_per_s")


@dataclass
class ModelRecord:
    name: str
    model: dict
    training: dict
    data_fingerprint: str
    run_id: str | None
    table1: dict | None
    train_seconds: float
    graphs_per_s: float
    crops_per_s: float
    final_loss: float
    #: sha256 of the checkpoint as written: a truncated or altered checkpoint is trained again
    checkpoint_sha256: str = ""
    reused: bool = False

    def record(self) -> dict:
        """What ``<name>.json`` holds: everything but the run id, the timings and ``reused``."""
        return {k: v for k, v in self.__dict__.items() if k not in STATS_FIELDS and k != "reused"}

    def stats(self) -> dict:
        return {k: self.__dict__[k] for k in STATS_FIELDS}


def model_paths(profile: Profile, name: str) -> tuple[Path, Path]:
    """(record ``models/<name>.json``, checkpoint ``models/<name>.pt``); the record of their
    bytes is ``models/<name>.files.json`` (:func:`hms.core.shards.record_path`)."""
    return profile.paths.models / f"{name}.json", profile.paths.models / f"{name}.pt"


def model_digest(config: dict, training: dict, fingerprint: str) -> str:
    """What a model is made from: its config, the schedule and the data (the record's input digest)."""
    return hashlib.sha256(json.dumps([config, training, fingerprint], sort_keys=True).encode()).hexdigest()[:16]


def _write_model(profile: Profile, rec: ModelRecord) -> None:
    """The record, then the stats, then the record of both files' bytes (last: a kill before it
    leaves the model unfinished, and it is trained again)."""
    rec_path, ckpt = model_paths(profile, rec.name)
    record_path(rec_path).unlink(missing_ok=True)
    atomic_write_text(rec_path, json.dumps(rec.record(), indent=1, sort_keys=True) + "\n")
    atomic_write_text(stats_path(rec_path), json.dumps(rec.stats(), indent=1, sort_keys=True) + "\n")
    write_record(rec_path, [ckpt], model_digest(rec.model, rec.training, rec.data_fingerprint), f"models/{rec.name}")


def _read_model(profile: Profile, name: str, digest: str | None = None) -> ModelRecord:
    """A model's record, its files checked against their record first (CorruptFileError names
    the damaged file); ``digest``: refused unless made from these inputs."""
    rec_path, _ = model_paths(profile, name)
    require_intact(rec_path, f"rerun trained_models to train it again (hms run --profile {profile.name} "
                             "--select trained_models)", digest)
    stats = {k: None for k in STATS_FIELDS}
    try:
        stats |= {k: v for k, v in json.loads(stats_path(rec_path).read_text()).items() if k in STATS_FIELDS}
    except (OSError, ValueError, AttributeError):
        pass  # the timings are informational: a missing stats file leaves them empty
    data = read_record(rec_path, lambda d: {**d, **stats}, "model record")
    try:
        return ModelRecord(**data)
    except TypeError as e:
        raise ValueError(f"{rec_path} is corrupt (not a model record: {e}); rerun trained_models") from None


def _train_config(profile: Profile, model: str | None = None):
    """The schedule; for ``model``, with its own seed when its spec sets one (``training.models.
    <name>.seed``: seeds of one model side by side in one run, on the same data)."""
    from hms.learning.config import train_preset

    t = profile.training
    seed = t.seed
    if model is not None and profile.training.models[model].seed is not None:
        seed = profile.training.models[model].seed
    return train_preset(t.schedule, seed=seed, device=t.device, threads=t.threads or None)


def feature_caches(profile: Profile) -> list[Path]:
    """The caches of the training stage that exist: text vectors, pooled crop features, crop stores."""
    d = profile.paths.features
    return sorted([*d.glob("*.npz"), *d.glob("crops_*.npy")]) if d.is_dir() else []


def model_caches(profile: Profile, config) -> list[Path]:
    """The feature caches a model's training reads: its encoder's text vectors; with images, the
    splits' crop stores (:mod:`hms.learning.crops`) and, for a frozen backbone, the pooled
    features of every crop."""
    from hms.learning.crops import store_path
    from hms.learning.data import SPLITS

    d = profile.paths.features
    caches = [d / f"text_{config.text_encoder}.npz"]
    if config.uses_images:
        caches += [store_path(d, split) for split in SPLITS]
    if config.uses_images and config.frozen_backbone:
        caches.append(d / f"pooled_{config.backbone}_{config.image_size}px.npz")
    return caches


#: ``progress(model name, step, steps, metrics)`` of the training stage; ``(name, 0, 0,
#: {"reused": True})`` for a model that is not trained again, ``(name, crops done, crops,
#: {"phase": "crop store" or "feature pass"})`` while a crop store is written or a frozen
#: backbone's feature pass runs
TrainProgress = Callable[[str, int, int, dict], None]


def train_profile_models(profile: Profile, progress: TrainProgress | None = None) -> list[ModelRecord]:
    """Train every model of ``profile.training.models`` on the profile's dataset (reusing those
    whose files are intact and made from the same config, schedule and data), each an MLflow
    run; return their records. Damaged feature caches are computed again, whether or not a
    model needs training.

    Each model trains in a fresh process of its own, ``training.processes`` at a time
    (:mod:`hms.learning.processes`): its data is let go with its process, and the models train
    side by side, each on ``training.threads`` torch threads, to the same bytes as one after the
    other (every model draws from its own seeded streams)."""
    from hms.learning.config import model_config_of
    from hms.learning.data import dataset_info
    from hms.learning.processes import run_in_processes

    data_dir = dataset_dir(profile)
    if not (data_dir / "index.json").exists():
        raise FileNotFoundError(f"{data_dir / 'index.json'} is missing: materialise dataset_split first "
                                f"(hms run --profile {profile.name} --select '*dataset_split')")
    tc = _train_config(profile)
    if tc.device != "cpu":  # a missing GPU stops here, before any work
        from hms.learning.train import resolve_device

        resolve_device(tc.device)
    # on the CPU this process does not import torch: the training processes do, and its import
    # would hold ~120 MiB of this process's own memory through the training (docs/BENCHMARKS.md)
    info = dataset_info(data_dir)
    profile.paths.models.mkdir(parents=True, exist_ok=True)
    damaged = {c for c in feature_caches(profile) if verify_record(c)}
    records: dict[str, ModelRecord] = {}
    train, repair = [], {}  # models to train; reused models whose feature caches are damaged
    for name, spec in profile.training.models.items():
        config = model_config_of(spec)
        try:
            old = _read_model(profile, name, model_digest(config.to_dict(), _train_config(profile, name).to_dict(),
                                                          info.fingerprint))
        except (ValueError, FileNotFoundError):
            old = None  # missing, damaged or made from other inputs: train it (again)
        if old is None:
            train.append(name)
            continue
        old.reused = True
        records[name] = old
        if progress:
            progress(name, 0, 0, {"reused": True})
        repair[name] = {c for c in model_caches(profile, config) if c in damaged or not c.exists()}
    rewritten = {c for name in train for c in model_caches(profile, model_config_of(profile.training.models[name]))}
    for name, caches in list(repair.items()):  # a plain rerun repairs the caches no training rewrites
        repair[name] = caches - rewritten
        rewritten |= caches
    tasks = [(name, name in train) for name in profile.training.models if name in train or repair.get(name)]
    tasks.sort(key=lambda t: -_expected_cost(profile, *t))  # the longest first: both processes finish near together
    from hms.learning.tracking import prepare_store_in_worker

    # the runs of trainings killed earlier marked, and the experiment made once, before the
    # processes write to it; in a worker, so that this process never opens MLflow
    prepare_store_in_worker(mlflow_uri(profile), f"hms-{profile.name}", any(trains for _, trains in tasks))

    def relay(event) -> None:
        if progress:
            progress(*event)

    done = run_in_processes(tasks, partial(_model_task, profile), training_processes(profile),
                            on_event=relay, what="training")
    for (name, _), rec in done.items():
        if rec is not None:
            records[name] = rec
    return [records[name] for name in profile.training.models]


def training_processes(profile: Profile) -> int:
    """How many models train at once: ``training.processes``, or (0) one per worker core on one
    torch thread each (``workers`` divided by ``training.threads``; one when torch picks its own
    thread count)."""
    t = profile.training
    if t.processes:
        return t.processes
    return max(1, profile.worker_count() // t.threads) if t.threads else 1


def _expected_cost(profile: Profile, name: str, train: bool) -> int:
    """A rank of how long a task takes, so that the longest start first: a frozen backbone's
    model (its feature pass over every crop, then training: 4.4 + 1.6 min against 4.1-4.6 for the
    others with images on ``paper``, 2026-12-20), then a model that trains its CNN on the crops,
    then one without images (1.0-1.2 min), then a cache repair alone."""
    from hms.learning.config import model_config_of

    config = model_config_of(profile.training.models[name])
    if not train:
        return 0
    if not config.uses_images:
        return 1
    return 3 if config.frozen_backbone else 2


def _model_task(profile: Profile, task: tuple[str, bool], emit) -> ModelRecord | None:
    """One model in its training process: prepare its data (writing its feature caches) and, when
    ``task`` says so, train it and write its files; its record, or None when only the caches
    were made."""
    from hms.learning.config import model_config_of
    from hms.learning.data import dataset_info
    from hms.learning.train import prepare_data, torch_threads, train_model

    name, train = task
    tc = _train_config(profile, name)
    config = model_config_of(profile.training.models[name])
    data_dir = dataset_dir(profile)
    info = dataset_info(data_dir)
    with torch_threads(tc.threads):  # the feature pass too: the same floats whatever the load
        data = prepare_data(data_dir, config, profile.paths.features, tc.device,
                            progress=lambda d, t, phase: emit((name, d, t, {"phase": phase})))
        from hms.core.memory import release_memory

        release_memory()  # the scene graphs read to featurise them: let go, given back
        if not train:
            return None
        ckpt = model_paths(profile, name)[1]
        r = train_model(data, config, tc, ckpt, mlflow_uri(profile), experiment=f"hms-{profile.name}", name=name,
                        progress=lambda s, n, m: emit((name, s, n, m)))
    losses = r.losses[-tc.batches_per_epoch:]
    rec = ModelRecord(name=name, model=config.to_dict(), training=tc.to_dict(), data_fingerprint=info.fingerprint,
                      run_id=r.run_id, table1=r.table1.to_dict() if r.table1 else None,
                      train_seconds=round(r.seconds, 3), graphs_per_s=round(r.graphs_per_s, 2),
                      crops_per_s=round(r.crops_per_s, 1),
                      final_loss=float(sum(losses) / max(1, len(losses))), checkpoint_sha256=file_digest(ckpt))
    _write_model(profile, rec)
    return rec


def check_models(profile: Profile) -> tuple[list[str], dict]:
    """``files_intact`` of trained_models: every model's record, checkpoint and stats-free files
    against their record (made from the current config, schedule and data), and every feature
    cache against its own; (problems, summary)."""
    from hms.learning.config import model_config_of
    from hms.learning.data import dataset_info

    hint = f"rerun trained_models (hms run --profile {profile.name} --select trained_models) to regenerate it"
    info = dataset_info(dataset_dir(profile))
    problems, files = [], 0
    for name, spec in profile.training.models.items():
        rec_path, _ = model_paths(profile, name)
        digest = model_digest(model_config_of(spec).to_dict(), _train_config(profile, name).to_dict(), info.fingerprint)
        problems += [f"{p}: {hint}" for p in verify_record(rec_path, digest)]
        files += len(record_files(rec_path))
    needed = {c for spec in profile.training.models.values() for c in model_caches(profile, model_config_of(spec))}
    problems += [f"{c} is missing (a feature cache the models read): {hint}" for c in sorted(needed) if not c.exists()]
    caches = feature_caches(profile)
    for c in caches:
        problems += [f"{p}: {hint}" for p in verify_record(c)]
    return problems, {"models": len(profile.training.models), "files": files, "feature_caches": len(caches)}


def paper_table1() -> dict:
    """The paper's Table I (``assets/paper_results.yaml``, from the shared reference)."""
    import yaml

    from hms.core.paths import assets_dir

    return yaml.safe_load((assets_dir() / "paper_results.yaml").read_text())["table1_accuracy"]


def build_table1(profile: Profile, records: list[ModelRecord]):
    """Table I as a pandas DataFrame: every paper row and the extra ones, container and object
    accuracy (%) with 95% bootstrap intervals over test graphs, beside the paper's numbers."""
    import pandas as pd

    from hms.dataset.stage import load_dataset
    from hms.learning.baselines import baseline_scores
    from hms.learning.evaluate import evaluation_samples, table1_accuracy
    from hms.learning.features import featurise_split
    from hms.learning.text import build_text_vectors
    from hms.world.priors import load_priors

    tc = _train_config(profile)
    paper = paper_table1()
    test = load_dataset(profile, "test")
    train = load_dataset(profile, "train")
    text = build_text_vectors(train + test, "glove", profile.paths.features / "text_glove.npz")
    graphs = featurise_split(test, text, None, with_crops=False)
    samples = evaluation_samples(graphs, tc.eval_seed, tc.eval_draws)
    priors = load_priors(profile, "train")
    by_name = {r.name: r for r in records}

    def pct(a):
        return None if a is None else round(100 * a["value"], 1)

    def ci(a):
        return None if a is None else f"{100 * a['low']:.1f}-{100 * a['high']:.1f}"

    rows = []

    def add(row, kind, accs, paper_key, what):
        c, o = accs
        p = paper.get(paper_key, {}) if paper_key else {}
        rows.append({"row": row, "kind": kind, "container": pct(c), "container_ci95": ci(c),
                     "paper_container": p.get("container"), "object": pct(o), "object_ci95": ci(o),
                     "paper_object": p.get("object"), "what": what})

    def baseline(name, category_of=None):
        scores, (has_c, has_o) = baseline_scores(name, graphs, test, samples, priors, category_of)
        t = table1_accuracy(samples, scores, 0.5, tc.eval_seed, tc.bootstrap)
        return (t.container.to_dict() if has_c and t.container else None,
                t.object.to_dict() if has_o and t.object else None)

    for row, kind, paper_key in PAPER_ROWS:
        if kind == "baseline":
            add(row, "baseline", baseline(row), paper_key, "non-learned (the authors' definition)")
        elif row in by_name and by_name[row].table1:
            t = by_name[row].table1
            add(row, "model", (t["container"], t["object"]), paper_key, _describe(by_name[row].model))
    for name in EXTRA_BASELINES:
        add(name, "baseline (extra)", baseline(name), None, "uses the generator's container types: nearly an oracle")
    for r in records:
        if r.name not in {x for x, _, _ in PAPER_ROWS} and r.table1:
            add(r.name, "model (extra)", (r.table1["container"], r.table1["object"]), None, _describe(r.model))
    for row, accs, what in _ceiling_rows(profile, train, test, text, graphs, samples, baseline):
        add(row, "ceiling" if row.startswith("ceiling") else "baseline (fair)", accs, None, what)
    return pd.DataFrame(rows)


def _ceiling_rows(profile: Profile, train, test, glove, graphs, samples, baseline):
    """Table I's rows beyond the paper that bound what the inputs allow (``hms.learning.ceilings``):
    the place and object ceilings with the target's category given, and per text encoder of the profile's
    models the same with the category a classifier reads in the description, and ``most_likely``
    given that inferred category (the fair version of the authors' baseline)."""
    from hms.learning.ceilings import (
        DescriptionClassifier,
        ObjectCeiling,
        PlaceCeiling,
        description_accuracy,
        held_out_targets,
        inferred_category,
        true_category,
    )
    from hms.learning.evaluate import table1_accuracy
    from hms.learning.features import featurise_split
    from hms.learning.text import build_text_vectors

    from hms.learning.evaluate import SampleScores

    tc = _train_config(profile)
    train_graphs = featurise_split(train, glove, None, with_crops=False)
    places = PlaceCeiling(train_graphs, train, tc.eval_seed)
    objects = ObjectCeiling(train_graphs, train, tc.eval_seed)

    def ceiling_row(category_of):
        scores = [SampleScores(p.places, o) for p, o in zip(places.scores(graphs, test, samples, category_of),
                                                            objects.scores(graphs, test, samples, category_of))]
        t = table1_accuracy(samples, scores, 0.5, tc.eval_seed, tc.bootstrap)
        return (t.container.to_dict() if t.container else None, t.object.to_dict() if t.object else None)

    rows = [("ceiling_given_category", ceiling_row(true_category),
             "the best any scorer of a place's room, container label and volume, and of an object's label "
             "and box (without the image), can do, category given")]
    targets = held_out_targets(test)
    for enc in sorted({s.text_encoder for s in profile.training.models.values()} | {"glove"}):
        text = glove if enc == "glove" else build_text_vectors(train + test, enc, profile.paths.features / f"text_{enc}.npz")
        classifier = DescriptionClassifier.fit(train, text)
        acc = description_accuracy(classifier, targets, text)
        read = (f"category read from the description by a {enc} nearest-centroid classifier (top-1 "
                f"{100 * acc['top1']:.0f}%, top-3 {100 * acc['top3']:.0f}% of {acc['descriptions']} held-out targets)")
        inferred = inferred_category(classifier, text)
        rows.append((f"most_likely_inferred_{enc}", baseline("most_likely", inferred), f"most_likely, {read}"))
        rows.append((f"ceiling_inferred_{enc}", ceiling_row(inferred), f"the ceiling, {read}"))
    return rows


def _describe(model: dict) -> str:
    parts = [model["variant"], model["text_encoder"]]
    if model["variant"] not in ("no_object_image", "context_vector"):
        parts.append(model["backbone"] + (" frozen" if model["frozen_backbone"] else ""))
    if model.get("target_text", "description") != "description":
        parts.append("target named by the category its description implies (nearest centroid)"
                     if model["target_text"] == "inferred_category" else f"target named by its {model['target_text']}")
    if model.get("box_area"):
        parts.append("box size and relative area")
    if model.get("text_scale", 1.0) != 1.0:
        parts.append(f"text vectors x{model['text_scale']:g}")
    return ", ".join(parts)


def table_markdown(df) -> str:
    def cell(v, c):
        return "" if v is None or v != v else (f"{v:.1f} ({c})" if c else f"{v:.1f}")

    lines = ["| row | container % (95% CI) | paper | object % (95% CI) | paper | model / note |",
             "| --- | ---: | ---: | ---: | ---: | --- |"]
    for r in df.to_dict("records"):
        pc = "" if r["paper_container"] is None or r["paper_container"] != r["paper_container"] else f"{r['paper_container']:g}"
        po = "" if r["paper_object"] is None or r["paper_object"] != r["paper_object"] else f"{r['paper_object']:g}"
        lines.append(f"| {r['row']} | {cell(r['container'], r['container_ci95'])} | {pc} | "
                     f"{cell(r['object'], r['object_ci95'])} | {po} | {r['what']} |")
    return "\n".join(lines)


def write_table1(profile: Profile, df) -> dict[str, Path]:
    """CSV, Markdown and LaTeX under ``runs/<profile>/tables/``."""
    from hms.core.io import write_table_files

    tex = df[["row", "container", "paper_container", "object", "paper_object"]].to_latex(
        index=False, na_rep="--", float_format="%.1f", escape=True,
        caption=f"Table I on the {profile.name} profile: accuracy (\\%) on the test split, balanced pairs, threshold 0.5",
        label="tab:table1")
    paths = write_table_files(profile.paths.tables, "table1", df.to_csv(index=False),
                              f"# Table I ({profile.name})\n\n" + table_markdown(df) + "\n", tex)
    write_record(paths["csv"], paths.values(), "", "tables/table1")  # tables/table1.files.json
    return paths


def check_table(profile: Profile, stem: str, asset: str) -> tuple[list[str], dict]:
    """``files_intact`` of a table's asset: its files (``tables/<stem>.*``) against
    ``tables/<stem>.files.json``; (problems, summary)."""
    output = profile.paths.tables / (f"{stem}.md" if stem == "tables" else f"{stem}.csv")
    hint = f"rerun {asset} (hms run --profile {profile.name} --select {asset}) to regenerate it"
    return [f"{p}: {hint}" for p in verify_record(output)], {"files": len(record_files(output))}


def load_records(profile: Profile) -> list[ModelRecord]:
    """The records of the profile's models, as the training stage wrote them, each checked
    against the record of its files (a damaged or edited one is refused by name)."""
    out = []
    for name in profile.training.models:
        path, _ = model_paths(profile, name)
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: materialise trained_models first "
                                    f"(hms run --profile {profile.name} --select trained_models)")
        out.append(_read_model(profile, name))
    return out


def text_report(profile: Profile) -> dict:
    """Per text encoder the models use: texts encoded and out-of-vocabulary words (from the
    cached vectors of the profile's dataset; encodes what the cache lacks)."""
    from itertools import chain

    from hms.learning.data import SplitHouses
    from hms.learning.text import build_text_vectors

    out = {}
    for enc in sorted({s.text_encoder for s in profile.training.models.values()}):
        houses = chain(SplitHouses(profile.paths.dataset, "train"), SplitHouses(profile.paths.dataset, "test"))
        r = build_text_vectors(houses, enc, profile.paths.features / f"text_{enc}.npz").report()
        out[enc] = {"texts": r["texts"], "texts_with_oov": r["texts_with_oov"], "oov_words": len(r["oov_words"]),
                    "most_common_oov": dict(list(r["oov_words"].items())[:15]),
                    "texts_without_vector": r["texts_without_vector"]}
    return out
