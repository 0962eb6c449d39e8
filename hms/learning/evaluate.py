"""Table I: classification accuracy on the test split, with a bootstrap interval over graphs.

The sampler draws, per test graph and its held-out hidden target, balanced positive/negative
pairs: rooms, containers and shelves (the "container" column, as the authors count it) and
objects (occluding the target or not, the "object" column). A node is correct when its score
is on the right side of 0.5. Draws from one graph are not independent, so the 95% interval
resamples graphs (with all their draws), not nodes.

:func:`table1_accuracy` takes any scores for the samples, so a non-learned baseline (which
scores nodes without a network) is measured over exactly the same pairs as the models.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from hms.core.memory import trim_heap
from hms.learning.batch import collate
from hms.learning.features import GraphFeatures
from hms.learning.model import HMSModel
from hms.learning.sampler import GraphSample, Sampler


@dataclass
class Accuracy:
    value: float  # fraction correct
    low: float  # 95% bootstrap interval over graphs
    high: float
    nodes: int  # scored nodes (two per pair)
    graphs: int

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Table1Row:
    container: Accuracy | None  # rooms, containers and shelves
    object: Accuracy | None

    def to_dict(self) -> dict:
        return {"container": self.container and self.container.to_dict(), "object": self.object and self.object.to_dict()}

    def metrics(self, prefix: str = "table1/") -> dict[str, float]:
        out = {}
        for col in ("container", "object"):
            a = getattr(self, col)
            if a is not None:
                out |= {f"{prefix}{col}": a.value, f"{prefix}{col}_low": a.low, f"{prefix}{col}_high": a.high}
        return out


@dataclass
class SampleScores:
    """Scores in [0, 1] of one sample's labelled nodes, in the sample's order."""

    places: np.ndarray
    objects: np.ndarray


def evaluation_samples(graphs: list[GraphFeatures], seed: int = 0, draws: int = 10) -> list[GraphSample]:
    """The test pairs: ``draws`` sampler draws per test graph (its held-out target)."""
    return Sampler(graphs, "test", seed).evaluation(draws)


@torch.no_grad()
def model_scores(model: HMSModel, graphs: list[GraphFeatures], samples: list[GraphSample],
                 graphs_per_batch: int = 20, device: str | None = None) -> list[SampleScores]:
    """The model's sigmoid scores for every sample's labelled nodes (eval mode: no dropout)."""
    device = device or next(model.parameters()).device
    was = model.training
    model.eval()
    out = []
    for i in range(0, len(samples), graphs_per_batch):
        chunk = samples[i : i + graphs_per_batch]
        b = collate(graphs, chunk, model.crops, image_size=model.config.image_size).to(device)
        s = model(b)
        p = torch.sigmoid(s.place_logits[b.place_samples]).cpu().numpy()
        o = torch.sigmoid(s.obj_logits[b.obj_samples]).cpu().numpy()
        pi = oi = 0
        for smp in chunk:
            out.append(SampleScores(p[pi : pi + len(smp.places)], o[oi : oi + len(smp.objects)]))
            pi += len(smp.places)
            oi += len(smp.objects)
        del b, s
        trim_heap()  # the batch's freed buffers given back: kept, the heap grew 0.5 GB (docs/BENCHMARKS.md)
    model.train(was)
    return out


def bootstrap_accuracy(correct: np.ndarray, total: np.ndarray, seed: int = 0, resamples: int = 1000) -> Accuracy | None:
    """Accuracy sum(correct) / sum(total) over graphs, and its 95% percentile bootstrap interval
    (graphs resampled with replacement)."""
    keep = total > 0
    correct, total = correct[keep].astype(np.float64), total[keep].astype(np.float64)
    if not len(total):
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(total), size=(resamples, len(total)))
    boot = correct[idx].sum(1) / total[idx].sum(1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return Accuracy(float(correct.sum() / total.sum()), float(lo), float(hi), int(total.sum()), int(len(total)))


def table1_accuracy(samples: list[GraphSample], scores: list[SampleScores], threshold: float = 0.5,
                    seed: int = 0, resamples: int = 1000) -> Table1Row:
    """Container and object accuracy of ``scores`` (one per sample) over the samples' labels."""
    graphs = sorted({s.graph for s in samples})
    row = {g: k for k, g in enumerate(graphs)}
    counts = np.zeros((len(graphs), 4))  # place correct, place total, object correct, object total
    for s, sc in zip(samples, scores, strict=True):
        k = row[s.graph]
        counts[k, 0] += np.sum((sc.places > threshold) == (s.place_labels > 0.5))
        counts[k, 1] += len(s.places)
        counts[k, 2] += np.sum((sc.objects > threshold) == (s.object_labels > 0.5))
        counts[k, 3] += len(s.objects)
    return Table1Row(bootstrap_accuracy(counts[:, 0], counts[:, 1], seed, resamples),
                     bootstrap_accuracy(counts[:, 2], counts[:, 3], seed + 1, resamples))


def evaluate_model(model: HMSModel, test_graphs: list[GraphFeatures], seed: int = 0, draws: int = 10,
                   resamples: int = 1000, threshold: float = 0.5) -> Table1Row:
    """Table I's two numbers for a model on featurised test graphs (see :func:`hms.learning.
    train.prepare_data`)."""
    samples = evaluation_samples(test_graphs, seed, draws)
    return table1_accuracy(samples, model_scores(model, test_graphs, samples), threshold, seed, resamples)
