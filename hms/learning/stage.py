"""The training stage and Table I as plain functions (the Dagster assets call these).

Files (under ``runs/<profile>/``):
    models/<name>.pt        the checkpoint of each model of ``training.models``
    models/<name>.json      its record: model and training config, data fingerprint, MLflow run,
                            timings, Table I row (container and object accuracy with 95% CIs)
    features/               text vectors per encoder, pooled crop features of frozen backbones
    mlflow/                 the MLflow store (``mlflow.db``, artifacts), one run per training
    tables/table1.{csv,md,tex}

A model is trained again only when its record is missing or no longer matches: another model or
training config, another version of the dataset (its fingerprint), or a checkpoint missing or
with other bytes than the record's sha256 (truncated, altered). An interrupted training resumes
from its last epoch (``<name>.resume.pt``, :func:`hms.learning.train.train_model`). The
non-learned baselines are scored on exactly the sampler's test pairs that the models are.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from hms.config import Profile
from hms.io import atomic_write_text
from hms.paths import profile_dir
from hms.shards import file_digest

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


def models_dir(profile: Profile) -> Path:
    return profile_dir(profile.name) / "models"


def tables_dir(profile: Profile) -> Path:
    return profile_dir(profile.name) / "tables"


def mlflow_uri(profile: Profile) -> str:
    """The profile's MLflow store: SQLite under ``runs/<profile>/mlflow/`` (artifacts beside it)."""
    d = profile_dir(profile.name) / "mlflow"
    d.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{d / 'mlflow.db'}"


def dataset_dir(profile: Profile) -> Path:
    return profile_dir(profile.name) / "dataset"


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


def _train_config(profile: Profile):
    from hms.learning.config import train_preset

    t = profile.training
    return train_preset(t.schedule, seed=t.seed, device=t.device, threads=t.threads or None)


def train_profile_models(profile: Profile, progress: Callable[[str, int, int], None] | None = None) -> list[ModelRecord]:
    """Train every model of ``profile.training.models`` on the profile's dataset (reusing those
    whose record still matches), each an MLflow run; return their records."""
    from hms.learning.config import model_config_of
    from hms.learning.data import dataset_info
    from hms.learning.train import prepare_data, resolve_device, train_model

    data_dir = dataset_dir(profile)
    if not (data_dir / "index.json").exists():
        raise FileNotFoundError(f"{data_dir / 'index.json'} is missing: materialise dataset_split first "
                                f"(hms run --profile {profile.name} --select '*dataset_split')")
    tc = _train_config(profile)
    resolve_device(tc.device)  # a missing GPU stops here, before any work
    info = dataset_info(data_dir)
    out_dir = models_dir(profile)
    out_dir.mkdir(parents=True, exist_ok=True)
    records, prepared = [], {}
    for name, spec in profile.training.models.items():
        config = model_config_of(spec)
        rec_path, ckpt = out_dir / f"{name}.json", out_dir / f"{name}.pt"
        if rec_path.exists() and ckpt.exists():
            try:
                old = json.loads(rec_path.read_text())
                if (old.get("model") == config.to_dict() and old.get("training") == tc.to_dict()
                        and old.get("data_fingerprint") == info.fingerprint
                        and old.get("checkpoint_sha256") == file_digest(ckpt)):
                    records.append(ModelRecord(**{**old, "reused": True}))
                    continue
            except (ValueError, TypeError):
                pass  # unreadable record: train again
        base = prepared.get(config.text_encoder)  # one read and featurisation per text encoder
        data = prepare_data(data_dir, config, profile_dir(profile.name) / "features", tc.device, base=base)
        if data.pooled_backbone is None:
            prepared[config.text_encoder] = data
        step_cb = (lambda s, n, m, _name=name: progress(_name, s, n)) if progress else None
        r = train_model(data, config, tc, ckpt, mlflow_uri(profile), experiment=f"hms-{profile.name}", name=name,
                        progress=step_cb)
        rec = ModelRecord(name=name, model=config.to_dict(), training=tc.to_dict(), data_fingerprint=info.fingerprint,
                          run_id=r.run_id, table1=r.table1.to_dict() if r.table1 else None,
                          train_seconds=round(r.seconds, 3), graphs_per_s=round(r.graphs_per_s, 2),
                          crops_per_s=round(r.crops_per_s, 1),
                          final_loss=float(sum(r.losses[-tc.batches_per_epoch:]) / max(1, len(r.losses[-tc.batches_per_epoch:]))),
                          checkpoint_sha256=file_digest(ckpt))
        d = dict(rec.__dict__)
        d.pop("reused")
        atomic_write_text(rec_path, json.dumps(d, indent=1, sort_keys=True) + "\n")
        records.append(rec)
    return records


def paper_table1() -> dict:
    """The paper's Table I (``assets/paper_results.yaml``, from the shared reference)."""
    import yaml

    from hms.paths import assets_dir

    return yaml.safe_load((assets_dir() / "paper_results.yaml").read_text())["table1_accuracy"]


def build_table1(profile: Profile, records: list[ModelRecord]):
    """Table I as a pandas DataFrame: every paper row and the extra ones, container and object
    accuracy (%) with 95% bootstrap intervals over test graphs, beside the paper's numbers."""
    import pandas as pd

    from hms.generation import load_dataset
    from hms.learning.baselines import baseline_scores
    from hms.learning.evaluate import evaluation_samples, table1_accuracy
    from hms.learning.features import featurise_split
    from hms.learning.text import build_text_vectors
    from hms.priors import load_priors

    tc = _train_config(profile)
    paper = paper_table1()
    test = load_dataset(profile, "test")
    train = load_dataset(profile, "train")
    text = build_text_vectors(train + test, "glove", profile_dir(profile.name) / "features" / "text_glove.npz")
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

    def baseline(name):
        scores, (has_c, has_o) = baseline_scores(name, graphs, test, samples, priors)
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
    return pd.DataFrame(rows)


def _describe(model: dict) -> str:
    parts = [model["variant"], model["text_encoder"]]
    if model["variant"] not in ("no_object_image", "context_vector"):
        parts.append(model["backbone"] + (" frozen" if model["frozen_backbone"] else ""))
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
    from hms.io import write_table_files

    tex = df[["row", "container", "paper_container", "object", "paper_object"]].to_latex(
        index=False, na_rep="--", float_format="%.1f", escape=True,
        caption=f"Table I on the {profile.name} profile: accuracy (\\%) on the test split, balanced pairs, threshold 0.5",
        label="tab:table1")
    return write_table_files(tables_dir(profile), "table1", df.to_csv(index=False),
                             f"# Table I ({profile.name})\n\n" + table_markdown(df) + "\n", tex)


def load_records(profile: Profile) -> list[ModelRecord]:
    """The records of the profile's models, as the training stage wrote them."""
    out = []
    for name in profile.training.models:
        path = models_dir(profile) / f"{name}.json"
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: materialise trained_models first "
                                    f"(hms run --profile {profile.name} --select trained_models)")
        try:
            out.append(ModelRecord(**json.loads(path.read_text())))
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path} is corrupt ({e}); delete it and rerun to retrain that model") from None
    return out


def text_report(profile: Profile) -> dict:
    """Per text encoder the models use: texts encoded and out-of-vocabulary words (from the
    cached vectors of the profile's dataset; encodes what the cache lacks)."""
    from hms.generation import load_dataset
    from hms.learning.text import build_text_vectors

    houses = load_dataset(profile, "train") + load_dataset(profile, "test")
    out = {}
    for enc in sorted({s.text_encoder for s in profile.training.models.values()}):
        r = build_text_vectors(houses, enc, profile_dir(profile.name) / "features" / f"text_{enc}.npz").report()
        out[enc] = {"texts": r["texts"], "texts_with_oov": r["texts_with_oov"], "oov_words": len(r["oov_words"]),
                    "most_common_oov": dict(list(r["oov_words"].items())[:15]),
                    "texts_without_vector": r["texts_without_vector"]}
    return out
