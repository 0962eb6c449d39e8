"""Training, as the paper: BCE, Adam at 1e-4, batches of 10 scene graphs, one MLflow run each.

Two steps, so that variants share the expensive part:

1. :func:`prepare_data` reads a dataset directory once: scene graphs, text vectors (cached per
   encoder), every graph featurised once with its rows of the split's crop store
   (:mod:`hms.learning.crops`, read when a batch needs them), and for a frozen backbone the
   pooled features of every crop, computed once and cached (float16).
2. :func:`train_model` trains one variant on it: a plain loop of sample -> collate -> forward ->
   loss -> step, logging per-step loss and accuracy to MLflow, then Table I on the test split,
   the checkpoint written and attached to the run.

Deterministic on the CPU: the model's initial weights, dropout, the sampler and the volume
jitter all draw from the seed, and torch computes on a fixed number of intra-op threads
(``training.threads``, 1 by default), so the same seed gives the same losses and weights bit for
bit, run after run, whatever else the machine is doing; an interrupted run resumes from its
last epoch to the same bytes. Why one thread: with two, the loss curve parts within a few
hundred steps whenever another process competes for a core (docs/ARCHITECTURE.md, "Deterministic
training").
"""

from __future__ import annotations

import time
from itertools import chain
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from hms.core.errors import ConfigError
from hms.core.npz import load_npz, save_npz
from hms.core.shards import record_path, verify_record, write_record
from hms.learning.backbones import CropEncoder, CropSequence, backbone_features
from hms.learning.batch import GraphBatch, collate
from hms.learning.checkpoint import save_checkpoint
from hms.learning.config import ModelConfig, TrainConfig
from hms.learning.crops import start_crops
from hms.learning.data import DatasetInfo, SplitHouses, dataset_info
from hms.learning.evaluate import Table1Row, evaluate_model
from hms.learning.features import GraphFeatures, featurise_split
from hms.learning.model import HMSModel
from hms.learning.sampler import Sampler
from hms.learning.text import TextVectors, build_text_vectors

ProgressFn = Callable[[int, int, dict], None]  # step, steps, metrics


@dataclass
class PreparedData:
    """A dataset read and featurised for one text encoder (and one frozen backbone, if any)."""

    dataset_dir: Path
    info: DatasetInfo
    text: TextVectors
    train: list[GraphFeatures]
    test: list[GraphFeatures]
    with_crops: bool
    pooled_backbone: str | None = None  # whose pooled features the graphs carry
    seconds: dict | None = None  # time of each preparation step
    target_text: str = "description"  # how the graphs name their targets (ModelConfig.target_text)


@contextmanager
def torch_threads(n: int | None):
    """torch's intra-op thread count set to ``n`` inside the block (None: left as it is)."""
    old = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("training.device: 'cuda' was asked for but torch sees no CUDA device "
                          "(torch.cuda.is_available() is False); use 'cpu'")
    if name not in ("cpu", "cuda"):
        raise ConfigError(f"training.device: unknown value {name!r}; expected cpu or cuda")
    return torch.device(name)


def _pooled_features(graphs: list[GraphFeatures], config: ModelConfig, info: DatasetInfo, cache: Path | None,
                     device: torch.device, batch: int = 32, progress=None) -> tuple[list[GraphFeatures], float]:
    """Attach a frozen backbone's pooled features of every crop, and let the crops go (the
    model reads the features only); cached per dataset fingerprint (made by one training
    process at a time: another that needs it waits and reads it)."""
    if cache is None:
        return _attach_pooled(graphs, config, info, None, device, batch, progress)
    from hms.core.io import cache_lock

    with cache_lock(cache):
        return _attach_pooled(graphs, config, info, cache, device, batch, progress)


def _attach_pooled(graphs: list[GraphFeatures], config: ModelConfig, info: DatasetInfo, cache: Path | None,
                   device: torch.device, batch: int, progress) -> tuple[list[GraphFeatures], float]:
    keys = [f"{g.house_id}/{o}" for g in graphs for o in g.obj_ids]
    feats = None
    if cache is not None and cache.exists() and not verify_record(cache):  # a damaged cache is computed again
        a = load_npz(cache)
        meta = {k: a[k].reshape(-1)[0] for k in ("fingerprint", "backbone", "image_size")}  # stored 1-d
        if (str(meta["fingerprint"]), str(meta["backbone"]), int(meta["image_size"])) == \
                (info.fingerprint, config.backbone, config.image_size):
            have = dict(zip(a["keys"].tolist(), range(len(a["keys"]))))
            if all(k in have for k in keys):
                rows = [have[k] for k in keys]
                # float16, as stored; in the cache's own order (the usual case) without a copy
                feats = a["features"] if rows == list(range(len(have))) else a["features"][rows]
    t0 = time.perf_counter()
    if feats is None:
        enc = CropEncoder(config.backbone, config.image_size, frozen=True).to(device)
        crops = CropSequence([g.obj_crop for g in graphs if g.obj_crop is not None])  # no copy of them all
        # float16 as the cache stores them: a run that computes them trains on the values a later
        # run reads back, and they take half the memory (0.3 GB on paper, not 0.6: computed)
        feats = backbone_features(enc, crops, batch, progress, dtype=torch.float16).numpy()
        if cache is not None:
            save_npz(cache, {"fingerprint": np.array(info.fingerprint), "backbone": np.array(config.backbone),
                             "image_size": np.array(config.image_size), "keys": np.array(keys, dtype=str),
                             "features": feats})
            write_record(cache, [], info.fingerprint, f"features/{cache.stem}")
    out, k = [], 0
    for g in graphs:  # the crops are let go: a frozen backbone's model reads its pooled features only
        out.append(replace(g, obj_pooled=feats[k : k + g.n_objects], obj_crop=None))
        k += g.n_objects
    return out, time.perf_counter() - t0


def prepare_data(dataset_dir: Path, config: ModelConfig, cache_dir: Path | None = None,
                 device: str = "cpu", base: PreparedData | None = None, progress=None) -> PreparedData:
    """Read and featurise ``dataset_dir`` for ``config``. Caches (text vectors, pooled crop
    features) go to ``cache_dir`` (default ``<dataset_dir>/../features``). ``base``: data
    already prepared for the same text encoder, reused (only pooled features are added).
    Image variants view their crops in the splits' crop stores (:mod:`hms.learning.crops`, under
    ``cache_dir``), written first when missing. ``progress(done, total, phase)``: the crops of a
    crop store being written ("crop store") and of a frozen backbone's feature pass ("feature
    pass"), when they run."""
    config.validate()
    dataset_dir = Path(dataset_dir)
    cache_dir = Path(cache_dir) if cache_dir else dataset_dir.parent / "features"
    seconds: dict[str, float] = {}
    if base is not None and Path(base.dataset_dir) == dataset_dir and base.text.encoder == config.text_encoder \
            and (base.with_crops or not config.uses_images) and base.target_text == config.target_text:
        data = base
    else:
        t0 = time.perf_counter()
        info = dataset_info(dataset_dir)
        # each pass reads the scene graphs again, one at a time: none is held (SplitHouses)
        train_h, test_h = SplitHouses(dataset_dir, "train"), SplitHouses(dataset_dir, "test")
        seconds["load"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        text = build_text_vectors(chain(train_h, test_h), config.text_encoder,
                                  cache_dir / f"text_{config.text_encoder}.npz")
        seconds["text"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        with_crops = config.uses_images
        read_category = None
        if config.target_text == "inferred_category":  # fit on the training targets' descriptions only
            from hms.learning.ceilings import DescriptionClassifier, category_reader

            read_category = category_reader(DescriptionClassifier.fit(train_h, text), text)
        splits = []
        for split, houses in (("train", train_h), ("test", test_h)):
            crops = start_crops(houses, split, dataset_dir, info.fingerprint, cache_dir,
                                progress and (lambda d, t: progress(d, t, "crop store"))) if with_crops else None
            splits.append(featurise_split(houses, text, dataset_dir, with_crops, crops, config.target_text,
                                          read_category))
        data = PreparedData(dataset_dir, info, text, *splits, with_crops, seconds=seconds,
                            target_text=config.target_text)
        seconds["featurise"] = time.perf_counter() - t0
    if config.uses_images and config.frozen_backbone and data.pooled_backbone != config.backbone:
        dev = resolve_device(device)
        cache = cache_dir / f"pooled_{config.backbone}_{config.image_size}px.npz"
        both, secs = _pooled_features(data.train + data.test, config, data.info, cache, dev,
                                      progress=progress and (lambda d, t: progress(d, t, "feature pass")))
        n = len(data.train)
        data = replace(data, train=both[:n], test=both[n:], pooled_backbone=config.backbone, with_crops=False,
                       seconds={**(data.seconds or {}), "pooled_features": secs})
    return data


@dataclass
class StepResult:
    loss: float
    place_loss: float
    object_loss: float
    place_correct: int
    place_total: int
    object_correct: int
    object_total: int
    crops: int  # crops through the CNN this step


def loss_and_counts(model: HMSModel, b: GraphBatch) -> tuple[torch.Tensor, StepResult]:
    """BCE over the sampled places plus BCE over the sampled objects (each a mean, as the authors)."""
    s = model(b)
    pl, ol = s.place_logits[b.place_samples], s.obj_logits[b.obj_samples]
    place_loss = F.binary_cross_entropy_with_logits(pl, b.place_labels) if len(pl) else pl.sum()
    object_loss = F.binary_cross_entropy_with_logits(ol, b.obj_labels) if len(ol) else ol.sum()
    loss = place_loss + object_loss
    with torch.no_grad():
        pc = int(((pl > 0) == (b.place_labels > 0.5)).sum())
        oc = int(((ol > 0) == (b.obj_labels > 0.5)).sum())
    crops = len(b.obj_crops) if b.obj_crops is not None and model.crops == "images" else 0
    return loss, StepResult(loss.item(), place_loss.item(), object_loss.item(), pc, len(pl), oc, len(ol), crops)


@dataclass
class TrainResult:
    run_id: str | None
    checkpoint: Path
    config: ModelConfig
    train_config: TrainConfig
    losses: list[float]  # per step
    place_accuracy: list[float]  # per step
    object_accuracy: list[float]  # per step (nan where a step had no object pair)
    table1: Table1Row | None
    seconds: float  # the training loop
    graphs_per_s: float
    crops_per_s: float


def run_name(config: ModelConfig) -> str:
    """e.g. ``hms-glove-small``, ``hms-glove-efficientnet_lite0-frozen``, ``context_vector-glove``."""
    parts = [config.variant, config.text_encoder]
    if config.uses_images:
        parts.append(config.backbone + ("-frozen" if config.frozen_backbone else ""))
    return "-".join(parts)


def resume_path(checkpoint: Path) -> Path:
    """Where an unfinished training run keeps its state: ``<name>.resume.pt`` beside the checkpoint."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + ".resume.pt")


def save_resume_state(path: Path, state: dict, config: ModelConfig, tc: TrainConfig, info) -> None:
    """The state after a whole epoch (weights, optimizer, every random stream, the losses so far),
    written atomically: a kill -9 at any moment leaves the previous epoch's state or this one."""
    import io

    from hms.core.io import atomic_write_bytes

    buf = io.BytesIO()
    torch.save({"format": "hms-resume-1", "model_config": config.to_dict(), "train_config": tc.to_dict(),
                "data_fingerprint": info.fingerprint, **state}, buf)
    record_path(path).unlink(missing_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    write_record(path, [], info.fingerprint, f"resume/{path.stem}")  # last: a state without it is not used


def load_resume_state(path: Path, config: ModelConfig, tc: TrainConfig, info) -> dict | None:
    """The saved state if it belongs to this model, schedule and data; None otherwise (or when it
    is unreadable: the run then starts over, it never resumes from a broken file)."""
    if not path.exists() or verify_record(path):  # no record, or other bytes than written: start over
        return None
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain values only: never runs code
    except Exception:
        return None
    if not isinstance(saved, dict) or saved.get("format") != "hms-resume-1":
        return None
    if (saved["model_config"], saved["train_config"], saved["data_fingerprint"]) != (config.to_dict(), tc.to_dict(),
                                                                                    info.fingerprint):
        return None
    return saved


def train_model(data: PreparedData, config: ModelConfig, train_config: TrainConfig, checkpoint: Path,
                tracking_uri: str | None = None, experiment: str | None = None, name: str | None = None,
                evaluate: bool = True, progress: ProgressFn | None = None) -> TrainResult:
    """Train ``config`` on prepared data; write ``checkpoint``; track it as an MLflow run in
    ``tracking_uri`` (none: untracked) of ``experiment`` (default ``hms-<profile>``)."""
    config.validate()
    tc = train_config.validate()
    device = resolve_device(tc.device)
    if config.uses_images and not config.frozen_backbone and not data.with_crops:
        raise ValueError("train_model: the data was prepared without crops; prepare it for an image variant")
    if config.frozen_backbone and config.uses_images and data.pooled_backbone != config.backbone:
        raise ValueError(f"train_model: the data carries no pooled {config.backbone} features; "
                         "prepare it with this config")
    with torch_threads(tc.threads):  # a fixed count: the same floats whatever the load (module docstring)
        return _train(data, config, tc, device, checkpoint, tracking_uri, experiment, name or run_name(config),
                      evaluate, progress)


def _train(data: PreparedData, config: ModelConfig, tc: TrainConfig, device: torch.device, checkpoint: Path,
           tracking_uri: str | None, experiment: str | None, name: str, evaluate: bool,
           progress: ProgressFn | None) -> TrainResult:
    """The loop of :func:`train_model` (validated arguments, threads set)."""
    tracker = None
    try:
        torch.manual_seed(tc.seed)
        model = HMSModel(config).to(device)
        optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=tc.lr)
        sampler = Sampler(data.train, "train", tc.seed)
        jitter_rng = np.random.default_rng([tc.seed, 1])
        if tracking_uri:
            from hms.learning.tracking import MlflowRun

            tracker = MlflowRun(tracking_uri, experiment or f"hms-{data.info.profile}", name,
                                tags={"profile": data.info.profile, "variant": config.variant})
            tracker.log_params({**{f"model.{k}": v for k, v in config.to_dict().items()},
                                **{f"training.{k}": v for k, v in tc.to_dict().items()},
                                "data.profile": data.info.profile, "data.fingerprint": data.info.fingerprint,
                                "data.train_graphs": len(data.train), "data.test_graphs": len(data.test),
                                "torch": torch.__version__, "torch.threads": torch.get_num_threads(),
                                "text.oov_words": len(data.text.report()["oov_words"])})
            tracker.log_dict(data.text.report(), "text_vectors.json")
        losses, pacc, oacc = [], [], []
        graphs_seen = crops_seen = 0
        state_path = resume_path(checkpoint)
        start, before = 0, 0.0
        saved = load_resume_state(state_path, config, tc, data.info)
        if saved is not None:  # an interrupted run of the same model, config and data: go on from there
            model.load_state_dict(saved["model"])
            optimizer.load_state_dict(saved["optimizer"])
            sampler.restore(saved["sampler"])
            jitter_rng.bit_generator.state = saved["jitter_rng"]
            torch.set_rng_state(saved["torch_rng"])
            losses, pacc, oacc = saved["losses"], saved["pacc"], saved["oacc"]
            graphs_seen, crops_seen, start, before = (saved["graphs_seen"], saved["crops_seen"], saved["step"],
                                                      saved["seconds"])
            if tracker:
                tracker.set_tags({"resumed_from_step": str(start)})
        batches = sampler.batches(tc.graphs_per_batch)
        model.train()
        t0 = time.perf_counter() - before
        for step in range(start, tc.steps):
            samples = next(batches)
            b = collate(data.train, samples, model.crops, jitter_rng, tc.volume_jitter, config.image_size).to(device)
            loss, r = loss_and_counts(model, b)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(r.loss)
            pacc.append(r.place_correct / max(r.place_total, 1))
            oacc.append(r.object_correct / r.object_total if r.object_total else float("nan"))
            graphs_seen += len(samples)
            crops_seen += r.crops
            metrics = {"train/loss": r.loss, "train/place_loss": r.place_loss, "train/object_loss": r.object_loss,
                       "train/container_accuracy": pacc[-1]}
            if r.object_total:
                metrics["train/object_accuracy"] = oacc[-1]
            if tracker:
                tracker.log_metrics(metrics, step)
            if progress:
                progress(step + 1, tc.steps, metrics)
            if (step + 1) % tc.batches_per_epoch == 0 and step + 1 < tc.steps:  # every epoch: resumable
                save_resume_state(state_path, {
                    "model": model.state_dict(), "optimizer": optimizer.state_dict(), "sampler": sampler.state(),
                    "jitter_rng": jitter_rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                    "losses": losses, "pacc": pacc, "oacc": oacc, "graphs_seen": graphs_seen,
                    "crops_seen": crops_seen, "step": step + 1, "seconds": time.perf_counter() - t0,
                }, config, tc, data.info)
        seconds = time.perf_counter() - t0
        model.eval()
        table = evaluate_model(model, data.test, tc.eval_seed, tc.eval_draws, tc.bootstrap) if evaluate and data.test else None
        save_checkpoint(checkpoint, model, data.info, tc.to_dict())
        state_path.unlink(missing_ok=True)  # finished: nothing to resume
        record_path(state_path).unlink(missing_ok=True)
        last = max(1, tc.batches_per_epoch)
        final = {"final/train_loss": float(np.mean(losses[-last:])),
                 "final/train_container_accuracy": float(np.mean(pacc[-last:])),
                 "final/train_object_accuracy": float(np.nanmean(oacc[-last:])) if np.isfinite(oacc[-last:]).any() else float("nan"),
                 "time/train_s": seconds, "time/graphs_per_s": graphs_seen / seconds,
                 "time/crops_per_s": crops_seen / seconds}
        final |= {f"time/prepare_{k}_s": v for k, v in (data.seconds or {}).items()}
        if table:
            final |= table.metrics()
        if tracker:
            tracker.log_metrics({k: v for k, v in final.items() if np.isfinite(v)}, tc.steps)
            tracker.log_artifact(Path(checkpoint), "checkpoint")
            tracker.end()
        return TrainResult(tracker.run_id if tracker else None, Path(checkpoint), config, tc, losses, pacc, oacc, table,
                           seconds, graphs_seen / seconds, crops_seen / seconds)
    except BaseException:
        if tracker:
            tracker.end("FAILED")
        raise


def train_variant(dataset_dir: Path, config: ModelConfig, train_config: TrainConfig, checkpoint: Path,
                  tracking_uri: str | None = None, cache_dir: Path | None = None, **kwargs) -> TrainResult:
    """:func:`prepare_data` then :func:`train_model`: one call from a dataset directory."""
    data = prepare_data(dataset_dir, config, cache_dir, train_config.device)
    return train_model(data, config, train_config, checkpoint, tracking_uri, **kwargs)
