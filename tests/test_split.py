"""The train/test split: held-out targets, hidden targets, planting, determinism of renders."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from hms.dataset.checks import check_split
from hms.dataset.stage import build_split, load_dataset
from hms.houses.plan import load_houses, shard_path
from hms.objects.held_out import held_out_models, held_out_set
from hms.vision.stage import build_renders


def test_one_model_per_category_is_held_out(ci_library, ci_profile):
    held = held_out_models(ci_library, ci_profile)
    assert set(held) == set(ci_library.by_category())
    assert all(len(v) == 1 for v in held.values())
    assert held == held_out_models(ci_library, ci_profile)  # seeded


def test_variants_of_held_out_models_are_held_out(ci_library, ci_profile):
    from dataclasses import replace

    from hms.objects.library import ObjectLibrary

    held = held_out_models(ci_library, ci_profile)["cups"][0]
    copy = replace(ci_library.get(held), id="cups_recoloured_copy", variant_of=held)
    lib = ObjectLibrary(root=ci_library.root, models=[*ci_library.models, copy])
    assert "cups_recoloured_copy" in held_out_set(lib, ci_profile)


def test_split_rules_hold(ci_run, ci_profile, ci_library):
    held = held_out_set(ci_library, ci_profile)
    train, test = load_dataset(ci_profile, "train"), load_dataset(ci_profile, "test")
    problems, summary = check_split({"train": train, "test": test}, held, ci_profile.detector.min_visible)
    assert problems == []
    assert summary["test_graphs_with_target"] == len(test) == 2
    for h in train:
        assert h.target is None and h.candidate_targets
        objs = {o.id: o for o in h.objects()}
        assert all(objs[c].model_id not in held and objs[c].visibility < 0.7 for c in h.candidate_targets)
    for h in test:
        t = next(o for o in h.objects() if o.id == h.target)
        assert t.model_id in held and t.visibility < 0.7 and t.removals is not None


def test_check_split_catches_violations(ci_run, ci_profile, ci_library):
    held = held_out_set(ci_library, ci_profile)
    train = load_dataset(ci_profile, "train")
    h = train[0]
    held_obj = next((o for o in h.objects() if o.model_id in held), None)
    visible = next(o for o in h.objects() if o.visibility >= 0.7)
    h.candidate_targets = list(h.candidate_targets) + [visible.id] + ([held_obj.id] if held_obj else [])
    problems, _ = check_split({"train": [h]}, held, 0.7)
    assert any("not hidden at the start" in p for p in problems)
    test = load_dataset(ci_profile, "test")
    test[0].target = None
    problems, _ = check_split({"test": test[:1]}, held, 0.7)
    assert any("without a hidden held-out target" in p for p in problems)


def test_planting_hides_a_held_out_object(ci_run, ci_profile, ci_library):
    """A test house whose held-out objects are all visible gets one planted behind another."""
    from hms.physics.planting import ensure_hidden_held_out, hidden_held_out
    from hms.physics.world import ShelfWorld
    from hms.vision.render import process_renderer

    held = held_out_set(ci_library, ci_profile)
    house = load_houses(ci_profile, "renders", "test")[0]
    # take away everything that hides a held-out object: now every held-out object is visible
    for _, s in house.shelves():
        hiding = {oc for o in s.objects if o.model_id in held for oc in (o.occluders or [])}
        s.objects = [o for o in s.objects if o.id not in hiding or o.model_id in held]
    renderer = process_renderer(ci_profile)
    if hidden_held_out(house, ci_library, ci_profile, renderer, held):  # hidden by held-out ones: drop those too
        for _, s in house.shelves():
            s.objects = [o for o in s.objects if o.model_id in held or not o.occluders]
    assert not hidden_held_out(house, ci_library, ci_profile, renderer, held)
    world = ShelfWorld()
    try:
        stats = ensure_hidden_held_out(house, ci_library, ci_profile, world, renderer)
    finally:
        world.close()
    assert stats["planted"] == 1 and stats["plant_attempts"] >= 1
    assert hidden_held_out(house, ci_library, ci_profile, renderer, held)
    planted = [s for _, s in house.shelves() if s.settle and s.settle.get("planted")]
    assert planted and planted[0].settle["verified"]


def test_renders_and_split_are_byte_identical_when_regenerated(ci_run, ci_profile):
    def digest(folder):
        return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.endswith(".stats.json")}

    renders = ci_profile.paths.stage("renders", "test")
    dataset = ci_profile.paths.stage("dataset", "test")
    before_r, before_d = digest(renders), digest(dataset)
    shard_path(ci_profile, "renders", "test", 0).unlink()
    for p in renders.rglob("*.npz"):
        p.unlink()
    shard_path(ci_profile, "dataset", "test", 0).unlink()
    assert build_renders(ci_profile).ran == ["renders/test/00000"]
    assert build_split(ci_profile).ran == ["dataset/test/00000"]
    assert digest(renders) == before_r and digest(dataset) == before_d


def test_npz_writer_is_reproducible(tmp_path):
    from hms.core.npz import load_npz, save_npz

    arrays = {"a": np.arange(10, dtype=np.float32), "b": np.array(["x", "yz"], dtype="<U4")}
    save_npz(tmp_path / "1.npz", arrays)
    save_npz(tmp_path / "2.npz", arrays)
    assert (tmp_path / "1.npz").read_bytes() == (tmp_path / "2.npz").read_bytes()
    back = load_npz(tmp_path / "1.npz")
    assert (back["a"] == arrays["a"]).all() and list(back["b"]) == ["x", "yz"]
    (tmp_path / "1.npz").write_bytes(b"not a zip")
    import pytest

    with pytest.raises(ValueError, match="corrupt"):
        load_npz(tmp_path / "1.npz")


def _npz_in_memory(arrays: dict) -> bytes:
    """The archive as the writer built it before it streamed (each member whole, ``writestr``)."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, arr in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, member.getvalue(), compresslevel=3)
    return buf.getvalue()


def test_npz_writer_streams_the_arrays_to_the_same_bytes(tmp_path):
    """Each array is compressed into the file as numpy writes it (16 MiB chunks), not built in
    memory first: the same bytes as before, and far less than one more copy of the array held
    while saving (in memory it took three)."""
    import tracemalloc

    from hms.core.npz import save_npz

    rng = np.random.default_rng(0)
    arrays = {"features": rng.normal(size=(20000, 1280)).astype(np.float16),  # 49 MiB
              "keys": np.array([f"test_{i:05d}/o{i}" for i in range(20000)]), "encoder": np.array("glove"),
              "empty": np.zeros((0, 384), np.float32)}
    tracemalloc.start()
    try:
        save_npz(tmp_path / "a.npz", arrays)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert (tmp_path / "a.npz").read_bytes() == _npz_in_memory(arrays)
    assert peak < 2 * arrays["features"].nbytes, peak  # streamed: 1.2x (numpy's chunks); in memory: 3x
    with pytest.raises(OSError) as e:  # a folder in the way: the error names the file, nothing left
        (tmp_path / "dir.npz").mkdir()
        save_npz(tmp_path / "dir.npz", arrays)
    assert "dir.npz" in str(e.value) and not list(tmp_path.glob(".*tmp"))


def test_visible_height_bins_and_median():
    from hms.vision.layers import HEIGHT_BIN_NAMES, height_bin, height_histogram, histogram_quantile, visible_height_px

    assert [height_bin(v) for v in (0, 15.9, 16, 63, 64, 127, 128, 900)] == [
        "0-16", "0-16", "16-32", "48-64", "64-96", "96-128", "128+", "128+"]
    assert visible_height_px(None, 240) == 0 and visible_height_px((0.5, 0.5, 0.1, 0.125), 240) == 30
    stats = {"visible_height_px/16-32": 2, "visible_height_px/32-48": 2, "other": 5}
    hist = height_histogram(stats)
    assert list(hist) == list(HEIGHT_BIN_NAMES) and sum(hist.values()) == 4
    assert histogram_quantile(hist, 0.5) == 32.0 and histogram_quantile(hist, 0.25) == 24.0
    assert height_histogram({"shelves": 3}) == {} and histogram_quantile({}, 0.5) is None
    assert histogram_quantile({"128+": 1}, 0.5) == 128.0


def test_render_stats_count_every_object_by_visible_height(ci_run, ci_profile):
    import json

    from hms.core.shards import stats_path
    from hms.vision.layers import height_histogram

    for split in ("train", "test"):
        for shard in sorted(ci_profile.paths.stage("renders", split).glob("shard-[0-9]*[0-9].json")):
            stats = json.loads(stats_path(shard).read_text())
            assert sum(height_histogram(stats, "visible_height_px_all").values()) == stats["objects"]
            assert sum(height_histogram(stats, "visible_height_px").values()) == stats["detected"]
