"""The learning library on the ci dataset: text vectors, features, crops after removals, the
sampler, training (overfitting, determinism, MLflow), checkpoints."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from hms.learning.batch import collate
from hms.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from hms.learning.config import VARIANTS, ModelConfig, TrainConfig
from hms.learning.data import DatasetInfo, layers_path, load_split
from hms.learning.features import CONTAINER, ROOM, SHELF, detect_objects, featurise_house, object_crop
from hms.learning.model import HMSModel
from hms.learning.sampler import Sampler, full_graph
from hms.learning.text import GloveEncoder, build_text_vectors, text_vectors, words
from hms.learning.train import prepare_data, train_model


@pytest.fixture(scope="module")
def dataset_dir(ci_run, runs_dir) -> Path:
    return runs_dir / "ci" / "dataset"


@pytest.fixture(scope="module")
def data(dataset_dir, tmp_path_factory):
    """The ci dataset prepared once for GloVe with crops (shared by the tests below); one torch
    thread (tiny batches: a second thread only adds synchronisation on a shared 2-core machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield prepare_data(dataset_dir, ModelConfig(), tmp_path_factory.mktemp("features"))
    torch.set_num_threads(threads)


# --- text --------------------------------------------------------------------------------

def test_glove_phrase_is_mean_of_word_vectors_and_oov_is_counted(tmp_path, monkeypatch):
    enc = GloveEncoder()
    cache = tmp_path / "text_glove.npz"
    tv = text_vectors(["living_room", "red bottle of soda", "zzqxv bottle", "qqzzxx"], "glove", cache)
    e = enc.encode(["living", "room"]).vectors
    np.testing.assert_allclose(tv["living_room"], e.mean(0), rtol=1e-6)
    np.testing.assert_allclose(tv["zzqxv bottle"], enc.encode(["bottle"]).vectors[0], rtol=1e-6)
    assert not tv["qqzzxx"].any()
    rep = tv.report()
    assert rep["oov_words"] == {"qqzzxx": 1, "zzqxv": 1} and rep["texts_without_vector"] == ["qqzzxx"]
    assert words("Video_Games") == ["video", "games"]
    # cached: a second call encodes nothing (the encoder is never built), a new text only that one
    import hms.learning.text as text_mod

    built = []
    real = text_mod.make_encoder
    monkeypatch.setattr(text_mod, "make_encoder", lambda name: built.append(name) or real(name))
    again = text_vectors(["living_room", "zzqxv bottle"], "glove", cache)
    assert built == [] and again.oov["zzqxv bottle"] == ["zzqxv"]
    np.testing.assert_array_equal(again["living_room"], tv["living_room"])
    text_vectors(["living_room", "kitchen"], "glove", cache)
    assert built == ["glove"]
    assert not list(tmp_path.glob(".*tmp"))  # written atomically, no temporary left


def test_minilm_sentence_vectors(tmp_path):
    tv = text_vectors(["shampoo bottle", "hair", "canned_food"], "minilm", tmp_path / "text_minilm.npz")
    assert tv.dim == 384 and tv["hair"].shape == (384,)
    assert np.linalg.norm(tv["hair"]) == pytest.approx(1.0, abs=1e-4)
    sim = float(tv["shampoo bottle"] @ tv["hair"])
    assert sim > float(tv["canned_food"] @ tv["hair"])  # shampoo is closer to hair than canned food
    assert tv.report()["oov_words"] == {}


def test_a_minilm_vector_does_not_depend_on_the_texts_encoded_with_it(tmp_path):
    """Each text is encoded alone: in a batch a short text is padded to the longest, which moved
    its vector (by up to 1.4e-7), so adding a house to a dataset changed every text's vector."""
    from hms.core.npz import load_npz, save_npz

    texts = ["hair", "a red bottle of shampoo for dry and damaged hair", "canned_food"]
    together = text_vectors(texts, "minilm", tmp_path / "together.npz")
    for t in texts:
        alone = text_vectors([t], "minilm", tmp_path / f"{t[:4]}.npz")
        np.testing.assert_array_equal(alone[t], together[t])
    # a cache made the old way (in batches: no "encoding") is encoded again, not read
    cache = tmp_path / "together.npz"
    stale = {k: v for k, v in load_npz(cache).items() if k != "encoding"}
    stale["vectors"] = np.zeros_like(stale["vectors"])
    save_npz(cache, stale)
    from hms.core.shards import write_record

    write_record(cache, [], "minilm", "features/together")
    from hms.learning.text import cached_text_vectors

    with pytest.raises(FileNotFoundError, match="made by an earlier version .*rerun the stage"):
        cached_text_vectors(cache, "minilm")  # a reader (a search worker) is told, not given stale vectors
    again = text_vectors(texts, "minilm", cache)
    np.testing.assert_array_equal(again["hair"], together["hair"])
    assert "encoding" in load_npz(cache)


def test_every_dataset_string_has_a_vector(data, dataset_dir):
    houses = load_split(dataset_dir, "train") + load_split(dataset_dir, "test")
    for h in houses:
        for o in h.objects():
            assert data.text[o.class_label].shape == (50,) and data.text[o.description].any()


# --- features ---------------------------------------------------------------------------------

def test_features_follow_the_scene_graph(data, dataset_dir):
    h = load_split(dataset_dir, "train")[0]
    g = data.train[0]
    assert g.house_id == h.id and g.n_places == len(h.rooms) + sum(1 for _ in h.containers()) + sum(1 for _ in h.shelves())
    detected = [o for o in h.objects() if o.detected]
    assert g.obj_ids == [o.id for o in detected]
    np.testing.assert_allclose(g.obj_bbox, [o.bbox for o in detected], atol=1e-6)
    np.testing.assert_allclose(g.obj_text, [data.text[o.class_label] for o in detected])
    assert g.obj_crop.shape == (len(detected), 64, 64, 3)
    for t, info in g.targets.items():  # the path is the target's room, container, shelf
        r, c, s = info.path
        assert g.place_level[[r, c, s]].tolist() == [ROOM, CONTAINER, SHELF]
        assert g.place_parent[s] == c and g.place_parent[c] == r
        assert g.place_keys[s].split("/")[-1] in {sh.id for _, sh in h.shelves() if any(o.id == t for o in sh.objects)}


def _blocks(variant: str) -> list[tuple[str, int]]:
    """The blocks of an object's input row, in order: (name, width); crop: the CNN head's 256."""
    return {"hms": [("text", 50), ("bbox", 4), ("crop", 256)], "no_message_passing": [("text", 50), ("bbox", 4), ("crop", 256)],
            "no_object_label": [("bbox", 4), ("crop", 256)], "no_object_image": [("text", 50), ("bbox", 4)],
            "context_vector": [("bbox", 4), ("sim", 1)]}[variant]


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_object_has_its_own_features(data, variant):
    """The authors' code gave every object on a shelf the same vector in the no-image and
    context-vector variants: each block of each object's input row must come from that object
    (its label's vector, its box, its crop through the CNN, its label's similarity to the
    target), so objects that differ in a source differ in that block."""
    torch.manual_seed(0)
    model = HMSModel(ModelConfig(variant=variant)).eval()
    samples = [full_graph(g, i, g.candidate_targets[0]) for i, g in enumerate(data.train)]
    b = collate(data.train, samples, model.crops)
    with torch.no_grad():
        x = model.object_inputs(b)
        crop_codes = (model.crop_encoder(crops=b.obj_crops, features=b.obj_pooled)
                      if model.crop_encoder is not None else None)
    blocks = _blocks(variant)
    assert x.shape[1] == sum(w for _, w in blocks)
    expected = {"text": b.obj_text, "bbox": b.obj_bbox, "crop": crop_codes,
                "sim": b.obj_target_sim.unsqueeze(1)}
    # what each block is computed from, object by object, straight from the featuriser's output
    sources = {"text": torch.from_numpy(np.concatenate([g.obj_text for g in data.train])),
               "bbox": torch.from_numpy(np.concatenate([g.obj_bbox for g in data.train])),
               "crop": b.obj_crops.flatten(1) if b.obj_crops is not None else None,
               "sim": torch.stack([torch.nn.functional.cosine_similarity(b.obj_text[k], b.target_text[b.obj_graph[k]], 0)
                                   for k in range(len(b.obj_text))]).unsqueeze(1)}
    off, checked = 0, 0
    for name, width in blocks:
        got = x[:, off : off + width]
        off += width
        np.testing.assert_allclose(got.numpy(), expected[name].numpy(), rtol=1e-5, atol=1e-6, err_msg=f"{variant}: {name}")
        if name != "crop":  # the crop block is the CNN's code of the crop: compared per shelf below
            np.testing.assert_allclose(expected[name].numpy(), sources[name].numpy(), rtol=1e-5, atol=1e-6,
                                       err_msg=f"{variant}: {name} is not the object's own")
        for shelf in torch.unique(b.obj_shelf):
            on = b.obj_shelf == shelf
            n_sources = len(torch.unique(sources[name][on], dim=0))
            # at least as many distinct values as distinct sources (more: the last bit of a batched
            # cosine can differ between equal labels); fewer: objects share a value
            assert len(torch.unique(got[on], dim=0)) >= n_sources, f"{variant}: objects of a shelf share their {name}"
            checked += n_sources > 1
    assert checked > 0, "no shelf with two objects that differ"


def test_object_crop_after_removals(dataset_dir, ci_profile):
    from hms.vision.layers import load_shelf_layers

    # a hidden object that a known removal sequence uncovers
    h, shelf, target = next((h, s, o) for h in load_split(dataset_dir, "test") for _, s in h.shelves()
                            for o in s.objects if o.removals)
    layers, stored = load_shelf_layers(layers_path(dataset_dir, shelf))
    from hms.vision.layers import shelf_view

    view = shelf_view(ci_profile, layers)
    for oid, crop in stored.items():  # nothing removed: the crops the renders stage stored
        np.testing.assert_array_equal(object_crop(layers, view, oid), crop)
    start = {d.id for d in detect_objects(layers, frozenset(), ci_profile.detector.min_visible,
                                          ci_profile.detector.occluder_min_fraction)}
    assert start == set(stored)
    removed = frozenset(target.removals)
    after = detect_objects(layers, removed, ci_profile.detector.min_visible, ci_profile.detector.occluder_min_fraction)
    ids = {d.id for d in after}
    assert not ids & removed and target.id in ids and target.id not in start
    new = ids - start
    assert all(d.crop.shape == (64, 64, 3) for d in after)
    crop = next(d.crop for d in after if d.id == target.id)
    np.testing.assert_array_equal(crop, object_crop(layers, view, target.id, removed))
    # the search's featurisation takes the new view of the shelf
    g = featurise_house(h, build_text_vectors([h], "glove"), dataset_dir, observed={shelf.id: after})
    assert new <= set(g.obj_ids) and not removed & set(g.obj_ids)


# --- sampler ----------------------------------------------------------------------------------

def test_sampler_is_seeded_and_follows_the_levels(data):
    def batches(seed):
        it = Sampler(data.train, "train", seed).batches(4)
        return [next(it) for _ in range(5)]

    a, b, c = batches(3), batches(3), batches(4)
    key = lambda bs: [(s.graph, s.target, s.places.tolist(), s.objects.tolist()) for batch in bs for s in batch]
    assert key(a) == key(b) and key(a) != key(c)
    n_obj_pairs = 0
    for s in (s for batch in a for s in batch):
        g = data.train[s.graph]
        info = g.targets[s.target]
        assert s.target in g.candidate_targets
        pos, neg = s.places[0::2], s.places[1::2]
        assert (s.place_labels[0::2] == 1).all() and (s.place_labels[1::2] == 0).all()
        assert pos.tolist() == list(info.path)  # positives: the target's room, container, shelf
        assert g.place_level[neg].tolist() == [ROOM, CONTAINER, SHELF]
        assert not set(neg) & set(info.path)
        # a negative is a child of the previous level's positive or negative
        for lvl in (1, 2):
            assert g.place_parent[neg[lvl]] in (pos[lvl - 1], neg[lvl - 1])
        assert set(s.shelves.tolist()) == {pos[2], neg[2]}
        if len(s.objects):
            n_obj_pairs += 1
            occ, other = s.objects
            assert g.obj_shelf[occ] == g.obj_shelf[other] == info.path[2]
            assert occ in info.occluders and other not in info.occluders
            assert s.object_labels.tolist() == [1.0, 0.0]
    assert n_obj_pairs > 0
    test = Sampler(data.test, "test", 0).evaluation(2)
    assert [s.target for s in test] == [g.target for g in data.test for _ in range(2)]


# --- training -----------------------------------------------------------------------------------

def _tiny(data, graphs=2, targets=1):
    """Two training graphs with one target each: a dataset small enough to memorise."""
    train = [replace(g, candidate_targets=g.candidate_targets[:targets]) for g in data.train[:graphs]]
    return replace(data, train=train)


@pytest.mark.parametrize("variant", ["context_vector", "hms"])
def test_tiny_model_overfits_tiny_dataset(data, tmp_path, variant):
    """The whole training path (sampler, batches, message passing, both heads, Adam; for HMS the
    crops through the small CNN too) can fit a tiny dataset. lr 1e-3: at 2-3e-3 the paper's
    ReLU-after-every-layer nets sometimes collapse (dead units, loss stuck near 0.7)."""
    tiny = _tiny(data)
    cfg = ModelConfig(variant=variant)
    tc = TrainConfig(epochs=1, batches_per_epoch=600, graphs_per_batch=2, lr=1e-3, seed=0, volume_jitter=0.0)
    r = train_model(tiny, cfg, tc, tmp_path / "tiny.pt", evaluate=False)
    chance = 2 * np.log(2)  # two BCE terms at p = 0.5
    assert np.mean(r.losses[:5]) > 0.9 * chance
    assert np.mean(r.losses[-10:]) < 0.1 * chance
    model = load_checkpoint(tmp_path / "tiny.pt").model
    from hms.learning.evaluate import model_scores, table1_accuracy

    samples = Sampler(tiny.train, "train", 99).evaluation(10)
    row = table1_accuracy(samples, model_scores(model, tiny.train, samples))
    assert row.container.value >= 0.95 and row.object.value >= 0.95


def test_same_seed_same_loss_curve(data, tmp_path):
    tc = TrainConfig(epochs=1, batches_per_epoch=3, graphs_per_batch=2, seed=5)
    cfg = ModelConfig()
    a = train_model(data, cfg, tc, tmp_path / "a.pt", evaluate=False).losses
    b = train_model(data, cfg, tc, tmp_path / "b.pt", evaluate=False).losses
    c = train_model(data, cfg, replace(tc, seed=6), tmp_path / "c.pt", evaluate=False).losses
    assert a == b and a != c


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy's, inside MLflow's store
def test_training_is_an_mlflow_run(data, tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path}/mlflow/mlflow.db"
    tc = TrainConfig(epochs=1, batches_per_epoch=3, graphs_per_batch=2, eval_draws=1, bootstrap=50)
    r = train_model(data, ModelConfig(variant="no_object_image"), tc, tmp_path / "ck" / "m.pt", uri)
    client = MlflowClient(uri)
    run = client.get_run(r.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["model.variant"] == "no_object_image" and run.data.params["data.profile"] == "ci"
    assert [m.step for m in client.get_metric_history(r.run_id, "train/loss")] == [0, 1, 2]
    assert "table1/container" in run.data.metrics and "table1/container_low" in run.data.metrics
    arts = [a.path for a in client.list_artifacts(r.run_id, "checkpoint")]
    assert arts == ["checkpoint/m.pt"]
    assert "text_vectors.json" in [a.path for a in client.list_artifacts(r.run_id)]
    assert (tmp_path / "mlflow" / "artifacts").is_dir()  # beside the store, not in the cwd
    assert r.table1.container.graphs == len(data.test)


def test_a_target_named_by_its_inferred_category_reads_what_the_classifier_reads(dataset_dir, tmp_path):
    """``model.target_text: inferred_category`` (beyond the paper): each target's text is the
    vector of the category the training targets' description classifier reads in its description,
    in training and test graphs alike; the classifier gets some held-out targets wrong, so the
    test graphs differ from those named by the true category; without a classifier it is refused."""
    from hms.learning.ceilings import DescriptionClassifier, category_reader
    from hms.learning.features import featurise_split, target_name

    train, test = load_split(dataset_dir, "train"), load_split(dataset_dir, "test")
    text = build_text_vectors(train + test, "glove", None)
    read = category_reader(DescriptionClassifier.fit(train, text), text)
    wrong = 0
    for houses in (train, test):
        inferred = featurise_split(houses, text, None, with_crops=False, target_text="inferred_category",
                                   read_category=read)
        for h, g in zip(houses, inferred):
            objects = {o.id: o for o in h.objects()}
            for t, info in g.targets.items():
                np.testing.assert_array_equal(info.text, text[read(objects[t].description)])
                wrong += read(objects[t].description) != objects[t].category
    assert wrong > 0, "the classifier reads every ci target right: the test could not tell inferred from given"
    prepared = prepare_data(dataset_dir, ModelConfig(variant="no_object_image", target_text="inferred_category"), tmp_path)
    for houses, graphs in ((train, prepared.train), (test, prepared.test)):
        for h, g in zip(houses, graphs):
            objects = {o.id: o for o in h.objects()}
            for t, info in g.targets.items():
                np.testing.assert_array_equal(info.text, text[read(objects[t].description)])
    with pytest.raises(ValueError, match="needs the description classifier"):
        target_name(next(test[0].objects()), "inferred_category")
    assert ModelConfig(target_text="inferred_category").validate().to_dict()["target_text"] == "inferred_category"


def test_text_scale_multiplies_every_text_vector_the_model_reads_and_nothing_else(data):
    """``model.text_scale`` (beyond the paper, the MiniLM experiment): a model at scale s gives
    exactly the logits of the same weights at scale 1 fed the batch with every text vector (the
    places' labels, the objects' labels, the targets) times s, and the volumes, boxes and crops
    unchanged. A config stores the key only when it is not 1, and a bad value is refused."""
    from dataclasses import replace as dc_replace

    samples = [full_graph(g, i, g.target) for i, g in enumerate(data.test)]
    for variant in ("hms", "no_object_image"):
        torch.manual_seed(0)
        plain = HMSModel(ModelConfig(variant=variant)).eval()
        scaled = HMSModel(ModelConfig(variant=variant, text_scale=7.0)).eval()
        scaled.load_state_dict(plain.state_dict())
        b = collate(data.test, samples, plain.crops)
        T = plain.config.text_dim
        by_hand = dc_replace(b, target_text=b.target_text * 7, obj_text=b.obj_text * 7,
                             place_x=torch.cat([b.place_x[:, :T] * 7, b.place_x[:, T:]], 1))
        with torch.no_grad():
            got, want, unscaled = scaled(b), plain(by_hand), plain(b)
        torch.testing.assert_close(got.place_logits, want.place_logits)
        torch.testing.assert_close(got.obj_logits, want.obj_logits)
        assert not torch.allclose(got.place_logits, unscaled.place_logits), variant
    assert "text_scale" not in ModelConfig().to_dict()
    assert ModelConfig(text_scale=10.0).validate().to_dict()["text_scale"] == 10.0
    for bad in (0.0, 1000.0, True, "10"):
        with pytest.raises(ValueError, match="model.text_scale"):
            ModelConfig(text_scale=bad).validate()


# --- checkpoints ------------------------------------------------------------------------------

def test_checkpoint_round_trip_and_refusals(data, tmp_path):
    cfg = ModelConfig(variant="hms")
    torch.manual_seed(0)
    model = HMSModel(cfg).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, data.info, {"seed": 0})
    loaded = load_checkpoint(path, expect_data=data.info, expect_config=cfg)
    assert loaded.config == cfg and loaded.data == data.info and not loaded.model.training
    samples = [full_graph(g, i, g.target) for i, g in enumerate(data.test)]
    b = collate(data.test, samples, model.crops)
    with torch.no_grad():
        torch.testing.assert_close(loaded.model(b).place_logits, model(b).place_logits)
        torch.testing.assert_close(loaded.model(b).obj_logits, model(b).obj_logits)
    with pytest.raises(CheckpointError, match=r"m\.pt.*profile 'ci', not 'quick'"):
        load_checkpoint(path, expect_data=DatasetInfo("quick", data.info.fingerprint))
    with pytest.raises(CheckpointError, match=r"m\.pt.*another version"):
        load_checkpoint(path, expect_data=DatasetInfo("ci", "0" * 16))
    with pytest.raises(CheckpointError, match=r"m\.pt.*another model config.*variant"):
        load_checkpoint(path, expect_config=replace(cfg, variant="no_object_label"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match=r"bad\.pt"):
        load_checkpoint(bad)


def test_a_target_named_by_its_category_reads_the_category_vector(dataset_dir):
    """``model.target_text: category`` (beyond the paper): every target's text is its category's
    vector, everything else of the graph as with descriptions; a model config stores the key
    only when it is not the paper's (older records keep their digest)."""
    from hms.learning.features import featurise_split, target_name

    houses = load_split(dataset_dir, "train")[:3]
    text = build_text_vectors(houses, "glove", None)
    named = featurise_split(houses, text, None, with_crops=False)
    by_category = featurise_split(houses, text, None, with_crops=False, target_text="category")
    checked = 0
    for h, a, b in zip(houses, named, by_category):
        objects = {o.id: o for o in h.objects()}  # ids are per house
        np.testing.assert_array_equal(a.place_text, b.place_text)
        np.testing.assert_array_equal(a.obj_text, b.obj_text)
        for t in a.targets:
            o = objects[t]
            np.testing.assert_array_equal(a.targets[t].text, text[o.description])
            np.testing.assert_array_equal(b.targets[t].text, text[o.category])
            checked += not np.array_equal(text[o.description], text[o.category])
    assert checked > 0
    with pytest.raises(ValueError, match="target_text"):
        target_name(next(houses[0].objects()), "name")
    assert "target_text" not in ModelConfig().to_dict()
    assert ModelConfig(target_text="category").validate().to_dict()["target_text"] == "category"
