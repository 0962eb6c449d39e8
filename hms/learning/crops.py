"""The start crops of a split as one memory-mapped file, shared by the training processes.

Definitions:

- *start crop*: the 64 px image of a detected object cut from its shelf's render at the start,
  stored by the renders stage in the shelf's layer file (compressed, beside the depth layers).
- *crop store*: ``features/crops_<split>.npy``, every start crop of the split in one uint8 array
  ``(N, S, S, 3)``, in the featuriser's order (houses as the index lists them, then shelves, then
  the shelf's detections), with its record ``crops_<split>.files.json`` (sha256, and the dataset
  fingerprint it was made from).

Why a file and not arrays in memory: every image model trains in a process of its own
(:mod:`hms.learning.processes`), and each used to read and hold every crop of both splits (1.5 GB
on ``paper``). Mapped read-only from one file, the crops are pages of the page cache that the
processes share: two image models side by side hold one copy, not two, and the test split's
pages are read only when Table I is scored. The first process that needs a store writes it
(under :func:`hms.core.io.cache_lock`); the others wait and map what it wrote.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from hms.core.io import atomic_path, cache_lock
from hms.core.shards import record_path, verify_record, write_record
from hms.learning.data import layers_path, load_start_crops
from hms.world.scene_graph import House, Shelf


def store_path(cache_dir: Path, split: str) -> Path:
    return Path(cache_dir) / f"crops_{split}.npy"


def store_digest(fingerprint: str, split: str) -> str:
    """What a store is made from: the dataset's fingerprint and the split."""
    return f"{fingerprint}/{split}"


def detected_ids(shelf: Shelf) -> list[str]:
    """The objects of ``shelf`` with a start crop, in the featuriser's order."""
    return [o.id for o in shelf.objects if o.detected and o.bbox is not None]


def _shelves(houses: list[House]):
    return (s for h in houses for _, s in h.shelves())


def _write_store(path: Path, houses: list[House], dataset_dir: Path, digest: str,
                 progress: Callable[[int, int], None] | None) -> None:
    shelves = [s for s in _shelves(houses) if detected_ids(s)]
    n = sum(len(detected_ids(s)) for s in shelves)
    size = 64
    if shelves:  # the crop side, from the first stored crop
        first = load_start_crops(layers_path(dataset_dir, shelves[0]))
        size = next(iter(first.values())).shape[0] if first else size
    path.parent.mkdir(parents=True, exist_ok=True)
    record_path(path).unlink(missing_ok=True)
    with atomic_path(path) as tmp:
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(n, size, size, 3))
        k, last = 0, time.monotonic()
        for i, s in enumerate(shelves):
            stored = load_start_crops(layers_path(dataset_dir, s))
            for o in detected_ids(s):
                if o not in stored:
                    raise ValueError(f"{layers_path(dataset_dir, s)} has no crop of {o}: rerun the renders asset")
                out[k] = stored[o]
                k += 1
            if progress and (time.monotonic() - last > 1.0 or i == len(shelves) - 1):
                progress(k, n)
                last = time.monotonic()
        out.flush()
        del out
    write_record(path, [], digest, f"features/{path.stem}")


def start_crops(houses: list[House], split: str, dataset_dir: Path, fingerprint: str, cache_dir: Path,
                progress: Callable[[int, int], None] | None = None) -> np.ndarray:
    """The split's crop store, mapped read-only, written first when it is missing, damaged or
    of another dataset (``progress(crops done, crops)`` while it is written)."""
    path = store_path(cache_dir, split)
    digest = store_digest(fingerprint, split)
    with cache_lock(path):
        if not path.exists() or verify_record(path, digest):
            _write_store(path, houses, Path(dataset_dir), digest, progress)
        crops = np.load(path, mmap_mode="r", allow_pickle=False)
    expected = sum(len(detected_ids(s)) for s in _shelves(houses))
    if crops.ndim != 4 or len(crops) != expected:
        raise ValueError(f"{path} holds {len(crops)} crops where the {split} split has {expected}: "
                         f"delete it and rerun trained_models")
    return crops

