"""The start crops of a split as one file, read by rows by the training processes.

Definitions:

- *start crop*: the 64 px image of a detected object cut from its shelf's render at the start,
  stored by the renders stage in the shelf's layer file (compressed, beside the depth layers).
- *crop store*: ``features/crops_<split>.npy``, every start crop of the split in one uint8 array
  ``(N, S, S, 3)``, in the featuriser's order (houses as the index lists them, then shelves, then
  the shelf's detections), with its record ``crops_<split>.files.json`` (sha256, and the dataset
  fingerprint it was made from).

- *crop rows*: one graph's crops in a store (:class:`CropRows`), read from the file when a batch
  asks for them, then let go.

Why a file and not arrays in memory: every image model trains in a process of its own
(:mod:`hms.learning.processes`), and each used to read and hold every crop of both splits (1.5 GB
on ``paper``). Why read it (``pread``) and not map it: mapped, every page a process has touched
counts in its resident memory for as long as it lives (the training crops of ``paper``, 0.9 GB,
were resident in each image model's process by the end of its training, the test split's 0.5 GB
after Table I: docs/BENCHMARKS.md). Read, the pages stay in the kernel's page cache, which every
process shares and which the kernel drops under memory pressure; a process holds only the batch
it is working on. A batch's crops are one read per graph (its rows are contiguous). The first
process that needs a store writes it (under :func:`hms.core.io.cache_lock`); the others wait and
read what it wrote.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from hms.core.io import atomic_path, cache_lock
from hms.core.shards import record_path, verify_record, write_record
from hms.learning.data import layers_path, load_start_crops
from hms.world.scene_graph import House, Shelf


class CropStore:
    """A crop store file read by rows: ``len``, ``shape`` and slices (:class:`CropRows`); the
    rows themselves are read (``os.pread``) only when a slice is turned into an array."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fd = -1  # what close() sees if the header is refused
        with open(self.path, "rb") as f:
            version = np.lib.format.read_magic(f)
            read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                           else np.lib.format.read_array_header_2_0)
            shape, fortran, dtype = read_header(f)
            self.offset = f.tell()
        if fortran or dtype != np.uint8 or len(shape) != 4:
            raise ValueError(f"{self.path} is not a crop store (uint8 (N, S, S, 3) in C order); delete it and "
                             "rerun trained_models")
        self.shape: tuple[int, ...] = tuple(int(n) for n in shape)
        self.row_bytes = int(np.prod(self.shape[1:]))
        self._fd = os.open(self.path, os.O_RDONLY)

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __getitem__(self, s: slice) -> "CropRows":
        if not isinstance(s, slice):
            raise TypeError("CropStore: slices only (a graph's rows)")
        start, stop, step = s.indices(len(self))
        if step != 1:
            raise ValueError("CropStore: contiguous slices only")
        return CropRows(self, start, max(start, stop))

    def read(self, start: int, stop: int) -> np.ndarray:
        """Rows ``[start, stop)`` as a fresh array (the file's bytes, read, not mapped)."""
        out = np.empty((stop - start, *self.shape[1:]), dtype=np.uint8)
        view, pos = memoryview(out).cast("B"), self.offset + start * self.row_bytes
        done = 0
        while done < len(view):
            if hasattr(os, "preadv"):  # into the array itself (Linux)
                n = os.preadv(self._fd, [view[done:]], pos + done)
            else:  # macOS before 11: a copy of the bytes read
                chunk = os.pread(self._fd, len(view) - done, pos + done)
                n = len(chunk)
                view[done : done + n] = chunk
            if n <= 0:
                raise ValueError(f"{self.path} is shorter than its header says; delete it and rerun trained_models")
            done += n
        return out

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __del__(self) -> None:
        self.close()

    def __getstate__(self) -> dict:
        return {"path": self.path}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["path"])


class CropRows:
    """One graph's crops in a :class:`CropStore`: rows ``[start, stop)``, read when indexed
    (``rows[keep]``, ``np.asarray(rows)``); nothing of them is held in between."""

    def __init__(self, store: CropStore, start: int, stop: int) -> None:
        self.store, self.start, self.stop = store, start, stop

    def __len__(self) -> int:
        return self.stop - self.start

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self), *self.store.shape[1:])

    dtype = np.dtype(np.uint8)

    def __getitem__(self, index) -> np.ndarray:
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if step == 1:  # read those rows only
                return self.store.read(self.start + start, self.start + max(start, stop))
        return self.store.read(self.start, self.stop)[index]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        a = self.store.read(self.start, self.stop)
        return a if dtype is None else a.astype(dtype)


def store_path(cache_dir: Path, split: str) -> Path:
    return Path(cache_dir) / f"crops_{split}.npy"


def store_digest(fingerprint: str, split: str) -> str:
    """What a store is made from: the dataset's fingerprint and the split."""
    return f"{fingerprint}/{split}"


def detected_ids(shelf: Shelf) -> list[str]:
    """The objects of ``shelf`` with a start crop, in the featuriser's order."""
    return [o.id for o in shelf.objects if o.detected and o.bbox is not None]


def _shelves(houses: Iterable[House]):
    return (s for h in houses for _, s in h.shelves())


def _write_store(path: Path, houses: Iterable[House], dataset_dir: Path, digest: str,
                 progress: Callable[[int, int], None] | None) -> None:
    """Two passes over ``houses`` (a list, or :class:`hms.learning.data.SplitHouses` that reads
    them again): the crops' count and size, then the crops; no shelf is held between them."""
    n, first = 0, None
    for s in _shelves(houses):
        n += len(detected_ids(s))
        if first is None and detected_ids(s):
            first = load_start_crops(layers_path(dataset_dir, s))
    size = next(iter(first.values())).shape[0] if first else 64  # the crop side, from the first stored crop
    path.parent.mkdir(parents=True, exist_ok=True)
    record_path(path).unlink(missing_ok=True)
    # written, not mapped: a mapped store's written pages counted in the writing process's
    # resident set until it was closed (1,015 of its 1,171 MB on paper: docs/BENCHMARKS.md);
    # written, they are the kernel's page cache. The bytes are those np.save writes for the whole array.
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.uint8)),
                                                 "fortran_order": False, "shape": (n, size, size, 3)})
        k, last = 0, time.monotonic()
        for s in _shelves(houses):
            if not detected_ids(s):
                continue
            layers = layers_path(dataset_dir, s)
            stored = load_start_crops(layers)
            for o in detected_ids(s):
                if o not in stored:
                    raise ValueError(f"{layers} has no crop of {o}: rerun the renders asset")
                crop = np.ascontiguousarray(stored[o], dtype=np.uint8)
                if crop.shape != (size, size, 3):
                    raise ValueError(f"{layers}: the crop of {o} is {crop.shape}, not {(size, size, 3)} as the "
                                     "split's first: rerun the renders asset")
                f.write(memoryview(crop).cast("B"))
                k += 1
            if progress and (time.monotonic() - last > 1.0 or k == n):
                progress(k, n)
                last = time.monotonic()
        if k != n:  # the houses changed between the two passes: no store shorter than its header
            raise ValueError(f"{path}: {k} crops read where the split counted {n}; rerun trained_models")
    write_record(path, [], digest, f"features/{path.stem}")


def start_crops(houses: Iterable[House], split: str, dataset_dir: Path, fingerprint: str, cache_dir: Path,
                progress: Callable[[int, int], None] | None = None) -> CropStore:
    """The split's crop store, open for reading, written first when it is missing, damaged or
    of another dataset (``progress(crops done, crops)`` while it is written)."""
    path = store_path(cache_dir, split)
    digest = store_digest(fingerprint, split)
    with cache_lock(path):
        if not path.exists() or verify_record(path, digest):
            _write_store(path, houses, Path(dataset_dir), digest, progress)
        crops = CropStore(path)
    expected = sum(len(detected_ids(s)) for s in _shelves(houses))
    if crops.ndim != 4 or len(crops) != expected:
        raise ValueError(f"{path} holds {len(crops)} crops where the {split} split has {expected}: "
                         f"delete it and rerun trained_models")
    return crops

