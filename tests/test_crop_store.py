"""The crop store (hms.learning.crops): the start crops of a split in one memory-mapped file that
the training processes share, equal to the layer files' crops, written once, rewritten when
damaged or of another dataset, and written by one process while another waits and reads it."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np
import pytest

from hms.core.io import cache_lock
from hms.core.shards import verify_record
from hms.learning.crops import start_crops, store_digest, store_path
from hms.learning.data import dataset_info, load_split
from hms.learning.features import featurise_split
from hms.learning.text import build_text_vectors


@pytest.fixture(scope="module")
def dataset_dir(ci_run, runs_dir) -> Path:
    return runs_dir / "ci" / "dataset"


@pytest.mark.parametrize("split", ["train", "test"])
def test_graphs_view_the_store_and_see_the_layer_files_crops(dataset_dir, tmp_path, split):
    houses = load_split(dataset_dir, split)
    text = build_text_vectors(houses, "glove", None)
    store = start_crops(houses, split, dataset_dir, dataset_info(dataset_dir).fingerprint, tmp_path)
    assert isinstance(store, np.memmap) and not store.flags.writeable
    read = featurise_split(houses, text, dataset_dir, True)  # each shelf's crops from its layer file
    viewed = featurise_split(houses, text, dataset_dir, True, store)
    assert sum(g.n_objects for g in read) == len(store) > 0
    for a, b in zip(read, viewed, strict=True):
        assert a.obj_ids == b.obj_ids
        if a.obj_crop is None:
            assert b.obj_crop is None
            continue
        np.testing.assert_array_equal(a.obj_crop, b.obj_crop)
        assert np.shares_memory(b.obj_crop, store)  # a view of the mapped file, not a copy
    with pytest.raises(ValueError, match="crop store holds"):
        featurise_split(houses[1:], text, dataset_dir, True, store)


def test_a_damaged_or_foreign_store_is_written_again(dataset_dir, tmp_path):
    houses = load_split(dataset_dir, "test")
    fingerprint = dataset_info(dataset_dir).fingerprint
    path = store_path(tmp_path, "test")
    start_crops(houses, "test", dataset_dir, fingerprint, tmp_path)
    good = path.read_bytes()
    data = bytearray(good)
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    assert verify_record(path, store_digest(fingerprint, "test"))
    start_crops(houses, "test", dataset_dir, fingerprint, tmp_path)
    assert path.read_bytes() == good and not verify_record(path, store_digest(fingerprint, "test"))
    inode = path.stat().st_ino
    start_crops(houses, "test", dataset_dir, fingerprint, tmp_path)  # intact: read, not written
    assert path.stat().st_ino == inode
    start_crops(houses, "test", dataset_dir, "another-dataset", tmp_path)  # of other data: written again
    assert path.stat().st_ino != inode and not verify_record(path, store_digest("another-dataset", "test"))


def _map_store(dataset_dir: str, fingerprint: str, cache_dir: str, done) -> None:
    houses = load_split(Path(dataset_dir), "test")
    crops = start_crops(houses, "test", Path(dataset_dir), fingerprint, Path(cache_dir))
    done.put((os.stat(store_path(Path(cache_dir), "test")).st_ino, len(crops)))


def test_a_process_that_finds_the_store_being_written_waits_and_reads_it(dataset_dir, tmp_path):
    """The lock is what two training processes meet at: the second waits for the first's store
    and maps it, writing nothing (the file it maps is the first one's, same inode)."""
    houses = load_split(dataset_dir, "test")
    fingerprint = dataset_info(dataset_dir).fingerprint
    path = store_path(tmp_path, "test")
    ctx = mp.get_context("spawn")
    done = ctx.Queue()
    with cache_lock(path):  # this process is the first: it holds the store's lock
        waiter = ctx.Process(target=_map_store, args=(str(dataset_dir), fingerprint, str(tmp_path), done))
        waiter.start()
        time.sleep(4.0)  # long enough for the waiter to start and reach the lock
        assert waiter.is_alive() and not path.exists()  # it waits: nothing written beside us
        from hms.learning.crops import _write_store

        _write_store(path, houses, dataset_dir, store_digest(fingerprint, "test"), None)
        inode = path.stat().st_ino
    inode_seen, n = done.get(timeout=120)
    waiter.join(timeout=30)
    assert waiter.exitcode == 0
    assert inode_seen == inode == path.stat().st_ino and n == len(np.load(path, mmap_mode="r"))
