"""Training throughput per backbone and mode, idle and beside a busy core, with a fixed reference
workload timed in the same run.

    python benchmarks/training.py [--dataset runs/quick/dataset] [--models small,resnet18,
        efficientnet_lite0,efficientnet_lite0_frozen,no_object_image,context_vector]
        [--threads 1,2] [--steps 20] [--load idle,busy]

Per model: the data prepared once (text vectors, featurised graphs, a frozen backbone's pooled
features), then per thread count and load a 3-step warm-up and ``--steps`` training steps of the
paper's batch (10 scene graphs): graphs/s, crops/s, and the paper schedule's time (5000 steps)
extrapolated; for a frozen backbone also the feature pass's crops/s and its time on a paper-size
dataset (1500 graphs). ``busy``: a process of this script spins on one core for the whole
measurement (what another program on a laptop does), started before the warm-up and stopped
after; each busy row carries ``vs_idle``, its throughput over the idle row's of the same model
and threads. The default ``training.threads`` is 1 (docs/ARCHITECTURE.md, "Deterministic
training"). The reference (a fixed 4-layer CNN forward+backward on 100 random 64 px crops, best
of 6, 2 threads) is timed at the start and at the end: this VM's speed varies ~2x between days,
and a reference that moved means the machine was busy. Prints one JSON line per row, then the
reference.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from torch import nn

from hms.learning.config import ModelConfig, TrainConfig
from hms.learning.train import prepare_data, train_model


def reference() -> float:
    torch.manual_seed(0)
    layers, c = [], 3
    for w in (32, 64, 128, 256):
        layers += [nn.Conv2d(c, w, 3, 2, 1), nn.ReLU()]
        c = w
    m, x, best = nn.Sequential(*layers), torch.rand(100, 3, 64, 64), 9.0
    for _ in range(6):
        t = time.perf_counter()
        m(x).sum().backward()
        best = min(best, time.perf_counter() - t)
    return best * 1000


def _spin() -> None:
    end = time.monotonic() + 3600
    while time.monotonic() < end:
        pass


def main() -> None:
    import multiprocessing as mp

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="runs/quick/dataset")
    ap.add_argument("--models", default="small,resnet18,efficientnet_lite0,efficientnet_lite0_frozen,no_object_image,"
                    "context_vector")
    ap.add_argument("--threads", default="1,2", help="torch intra-op thread counts to measure (default 1,2)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--load", default="idle,busy", help="idle, busy (one core kept busy by another process), or both")
    args = ap.parse_args()
    threads = [int(t) for t in args.threads.split(",")]
    loads = args.load.split(",")
    work = Path(tempfile.mkdtemp(prefix="hms_train_bench_"))
    torch.set_num_threads(2)
    ref0 = reference()
    base = None
    for name in args.models.split(","):
        frozen = name.endswith("_frozen")
        if name in ("no_object_image", "context_vector"):
            cfg = ModelConfig(variant=name)
        else:
            cfg = ModelConfig(backbone=name.removesuffix("_frozen"), frozen_backbone=frozen)
        t = time.perf_counter()
        data = prepare_data(Path(args.dataset), cfg, work / "cache", base=base)
        prep = time.perf_counter() - t
        if not frozen:
            base = data
        n_crops = sum(g.n_objects for g in data.train + data.test)
        idle = {}
        for n in threads:
            for load in loads:
                busy = mp.get_context("spawn").Process(target=_spin, daemon=True) if load == "busy" else None
                if busy:
                    busy.start()
                try:
                    train_model(data, cfg, TrainConfig(epochs=1, batches_per_epoch=3, seed=0, threads=n),
                                work / f"{name}.pt", evaluate=False)
                    r = train_model(data, cfg, TrainConfig(epochs=1, batches_per_epoch=args.steps, seed=0, threads=n),
                                    work / f"{name}.pt", evaluate=False)
                finally:
                    if busy:
                        busy.terminate()
                        busy.join()
                per_step = r.seconds / args.steps
                row = {"model": name, "threads": n, "load": load, "graphs_per_s": round(r.graphs_per_s, 1),
                       "crops_per_s": round(r.crops_per_s), "ms_per_step": round(per_step * 1000),
                       "paper_schedule_min": round(per_step * 5000 / 60, 1), "prepare_s": round(prep, 1)}
                if load == "idle":
                    idle[n] = r.graphs_per_s
                elif n in idle:
                    row["vs_idle"] = round(r.graphs_per_s / idle[n], 2)
                if frozen:
                    row["feature_pass_crops_per_s"] = round(n_crops / data.seconds["pooled_features"])
                    paper_crops = 1500 * n_crops / (len(data.train) + len(data.test))
                    row["paper_feature_pass_min"] = round(paper_crops / row["feature_pass_crops_per_s"] / 60, 1)
                print(json.dumps(row), flush=True)
    torch.set_num_threads(2)
    print(json.dumps({"reference_ms_start": round(ref0, 1), "reference_ms_end": round(reference(), 1)}))


if __name__ == "__main__":
    main()
