"""The crop store (hms.learning.crops): the start crops of a split in one file that the training
processes share, equal to the layer files' crops, read by rows without staying resident, written
once, rewritten when damaged or of another dataset, and written by one process while another
waits and reads it."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np
import pytest

from hms.core.io import cache_lock
from hms.core.shards import verify_record
from hms.learning.crops import CropRows, CropStore, start_crops, store_digest, store_path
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
    assert isinstance(store, CropStore)
    read = featurise_split(houses, text, dataset_dir, True)  # each shelf's crops from its layer file
    viewed = featurise_split(houses, text, dataset_dir, True, store)
    assert sum(g.n_objects for g in read) == len(store) > 0
    for a, b in zip(read, viewed, strict=True):
        assert a.obj_ids == b.obj_ids
        if a.obj_crop is None:
            assert b.obj_crop is None
            continue
        assert isinstance(b.obj_crop, CropRows) and b.obj_crop.shape == a.obj_crop.shape
        np.testing.assert_array_equal(a.obj_crop, b.obj_crop)
        keep = np.arange(len(a.obj_crop))[::2]
        np.testing.assert_array_equal(a.obj_crop[keep], b.obj_crop[keep])  # what a batch asks for
        np.testing.assert_array_equal(a.obj_crop[1:3], b.obj_crop[1:3])
    with pytest.raises(ValueError, match="crop store holds"):
        featurise_split(houses[1:], text, dataset_dir, True, store)


def _rss() -> int:
    import psutil

    return psutil.Process().memory_info().rss


def test_reading_every_crop_leaves_none_of_them_resident(tmp_path):
    """The point of reading rows instead of mapping the file: after a pass over every crop the
    process holds none of them (mapped, each page touched stays in its resident set; measured
    here too, so that the check can tell the two apart)."""
    import pickle

    n, side = 3000, 64  # 3000 crops of 64 px: 36.9 MB
    crops = np.random.default_rng(0).integers(0, 256, size=(n, side, side, 3), dtype=np.uint8)
    path = tmp_path / "crops_train.npy"
    np.save(path, crops)
    size = crops.nbytes
    store = CropStore(path)
    rows = [store[i : i + 50] for i in range(0, n, 50)]
    before = _rss()
    total = 0
    for r in rows:
        total += int(r[np.arange(len(r))].sum(dtype=np.int64))
    assert total == int(crops.sum(dtype=np.int64))
    grew = _rss() - before
    del crops
    mapped = np.load(path, mmap_mode="r")
    before_mapped = _rss()
    for i in range(0, n, 50):
        np.asarray(mapped[i : i + 50][np.arange(50)])
    grew_mapped = _rss() - before_mapped
    assert grew_mapped > 0.8 * size, "the control: a mapped pass keeps the pages resident"
    assert grew < 0.2 * size, f"reading every crop left {grew / 2**20:.1f} MB resident"
    again = pickle.loads(pickle.dumps(store))  # a store travels by its path, not its descriptor
    np.testing.assert_array_equal(np.asarray(again[10:20]), np.asarray(store[10:20]))
    with pytest.raises(ValueError, match="contiguous"):
        store[::2]


def test_a_store_that_is_not_one_is_refused(tmp_path):
    path = tmp_path / "crops_train.npy"
    np.save(path, np.zeros((4, 8, 8), dtype=np.float32))
    with pytest.raises(ValueError, match="not a crop store"):
        CropStore(path)
    np.save(path, np.zeros((4, 8, 8, 3), dtype=np.uint8))
    path.write_bytes(path.read_bytes()[:-100])  # cut short
    with pytest.raises(ValueError, match="shorter than its header"):
        np.asarray(CropStore(path)[0:4])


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
    and reads it, writing nothing (the file it reads is the first one's, same inode)."""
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


def test_rows_read_the_same_without_preadv(tmp_path, monkeypatch):
    """Where the OS has no preadv (macOS before 11), the rows come through pread: the same bytes."""
    crops = np.random.default_rng(1).integers(0, 256, size=(20, 8, 8, 3), dtype=np.uint8)
    path = tmp_path / "crops_train.npy"
    np.save(path, crops)
    monkeypatch.delattr(os, "preadv", raising=False)
    np.testing.assert_array_equal(np.asarray(CropStore(path)[3:9]), crops[3:9])


def _rss_file_kb() -> int:
    """The file-backed part of this process's resident set (a mapped file's pages)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("RssFile:"))


def test_a_store_is_written_with_np_saves_bytes_and_none_of_it_resident(dataset_dir, tmp_path):
    """The store is written, not mapped: while it is written (read at its last progress call,
    every crop in the file) the writer's resident set holds none of its pages, and the file has
    the bytes ``np.save`` writes for the split's crops concatenated (those of the mapped writer
    before). The control maps a file of the same size and writes it: its pages are resident."""
    from hms.learning.crops import _shelves, detected_ids
    from hms.learning.data import layers_path, load_start_crops

    houses = load_split(dataset_dir, "train")
    crops = [load_start_crops(layers_path(dataset_dir, s))[o] for s in _shelves(houses) for o in detected_ids(s)]
    whole = np.stack(crops)
    expected = tmp_path / "expected.npy"
    np.save(expected, whole)
    seen = []
    base = _rss_file_kb()
    store = start_crops(houses, "train", dataset_dir, dataset_info(dataset_dir).fingerprint, tmp_path / "features",
                        lambda done, total: seen.append((done, total, _rss_file_kb())))
    assert seen[-1][0] == seen[-1][1] == len(whole)
    size_kb = whole.nbytes // 1024
    grew = seen[-1][2] - base
    mapped = np.lib.format.open_memmap(tmp_path / "control.npy", mode="w+", dtype=np.uint8, shape=whole.shape)
    before = _rss_file_kb()
    mapped[:] = whole
    grew_mapped = _rss_file_kb() - before
    del mapped
    assert grew_mapped > 0.8 * size_kb, "the control: a mapped file's written pages are resident"
    assert grew < 0.2 * size_kb, f"writing the store kept {grew} of its {size_kb} kB resident"
    assert store.path.read_bytes() == expected.read_bytes()


class _FewerTheSecondTime:
    """Houses read twice, as SplitHouses reads its files again: the second pass lacks the last
    house (its file changed between the writer's two passes)."""

    def __init__(self, houses) -> None:
        self.houses, self.passes = houses, 0

    def __iter__(self):
        self.passes += 1
        return iter(self.houses if self.passes == 1 else self.houses[:-1])


def test_a_store_whose_houses_change_between_the_passes_is_refused(dataset_dir, tmp_path):
    houses = _FewerTheSecondTime(load_split(dataset_dir, "train"))
    with pytest.raises(ValueError, match=r"crops_train\.npy: \d+ crops read where the split counted \d+"):
        start_crops(houses, "train", dataset_dir, dataset_info(dataset_dir).fingerprint, tmp_path / "features")
    assert houses.passes == 2 and os.listdir(tmp_path / "features") == [".crops_train.npy.lock"]  # nothing half-written


def test_a_crop_of_another_size_is_refused_naming_its_shelf_file(dataset_dir, tmp_path, monkeypatch):
    import hms.learning.crops as crops_module

    real, calls = crops_module.load_start_crops, []

    def smaller_from_the_second_shelf(path):
        calls.append(path)
        stored = real(path)
        # the first pass reads the first shelf's crops (their size); the second from its second shelf on
        return stored if len(calls) <= 2 else {o: c[:32, :32] for o, c in stored.items()}

    monkeypatch.setattr(crops_module, "load_start_crops", smaller_from_the_second_shelf)
    with pytest.raises(ValueError, match=r"renders/train/\S+\.npz: the crop of \S+ is \(32, 32, 3\), not \(64, 64, 3\)"):
        start_crops(load_split(dataset_dir, "train"), "train", dataset_dir, dataset_info(dataset_dir).fingerprint,
                    tmp_path / "features")
    assert os.listdir(tmp_path / "features") == [".crops_train.npy.lock"]  # nothing half-written
