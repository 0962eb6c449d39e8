"""The learning library on synthetic graphs (no dataset needed): shapes, batched message passing
against a plain per-graph loop, config refusals, the Table I statistics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hms.core.errors import ConfigError
from hms.learning.batch import collate, cosine, normalised_volume
from hms.learning.config import VARIANTS, ModelConfig, TrainConfig
from hms.learning.evaluate import SampleScores, bootstrap_accuracy, table1_accuracy
from hms.learning.features import CONTAINER, ROOM, SHELF, GraphFeatures, TargetInfo
from hms.learning.model import HMSModel
from hms.learning.sampler import GraphSample, full_graph

T = 50  # glove


def random_graph(rng: np.random.Generator, name: str, size: int = 32) -> GraphFeatures:
    """A random house: 1-3 rooms, 1-3 containers each, 1-3 shelves each, 0-4 objects a shelf."""
    level, parent = [], []
    rooms = list(range(rng.integers(1, 4)))
    level += [ROOM] * len(rooms)
    parent += [-1] * len(rooms)
    containers = []
    for r in rooms:
        for _ in range(rng.integers(1, 4)):
            containers.append(len(level))
            level.append(CONTAINER), parent.append(r)
    shelves = []
    for c in containers:
        for _ in range(rng.integers(1, 4)):
            shelves.append(len(level))
            level.append(SHELF), parent.append(c)
    obj_shelf = [s for s in shelves for _ in range(rng.integers(0, 5))]
    P, O = len(level), len(obj_shelf)
    return GraphFeatures(
        house_id=name,
        place_keys=[f"p{i}" for i in range(P)],
        place_level=np.array(level, dtype=np.int64),
        place_parent=np.array(parent, dtype=np.int64),
        place_text=rng.normal(size=(P, T)).astype(np.float32),
        place_volume=np.where(np.array(level) == CONTAINER, rng.uniform(0.1, 2.0, P), 0).astype(np.float32),
        obj_ids=[f"o{i}" for i in range(O)],
        obj_shelf=np.array(obj_shelf, dtype=np.int64),
        obj_text=rng.normal(size=(O, T)).astype(np.float32),
        obj_bbox=rng.uniform(size=(O, 4)).astype(np.float32),
        obj_crop=rng.integers(0, 256, size=(O, size, size, 3), dtype=np.uint8),
        targets={"t": TargetInfo((rooms[0], containers[0], shelves[0]), np.zeros(0, np.int64),
                                 rng.normal(size=T).astype(np.float32))},
        target="t",
    )


def reference_logits(model: HMSModel, g: GraphFeatures) -> tuple[dict[int, float], dict[int, float]]:
    """The paper's model written as a plain loop over one graph's nodes (the authors' style)."""
    cfg = model.config
    tt = torch.from_numpy(g.targets["t"].text)
    target = model.target_embed(tt)
    vol = normalised_volume(g, None, 0.0)
    emb = {i: model.place_embed(torch.cat([torch.from_numpy(g.place_text[i]), torch.tensor([vol[i]])]))
           for i in range(g.n_places)}

    def object_input(k: int) -> torch.Tensor:
        own = own_object_input(k)
        if not cfg.box_area:
            return own
        areas = [float(g.obj_bbox[j, 2] * g.obj_bbox[j, 3]) for j in range(g.n_objects) if g.obj_shelf[j] == g.obj_shelf[k]]
        a, lo, hi = float(g.obj_bbox[k, 2] * g.obj_bbox[k, 3]), min(areas), max(areas)
        rel = (a - lo) / (hi - lo) if hi - lo > 1e-12 else 1.0
        return torch.cat([own, torch.tensor([a ** 0.5, rel], dtype=own.dtype)])

    def own_object_input(k: int) -> torch.Tensor:
        text, bbox = torch.from_numpy(g.obj_text[k]), torch.from_numpy(g.obj_bbox[k])
        if cfg.variant == "context_vector":
            sim = torch.nn.functional.cosine_similarity(text, tt, dim=0)
            return torch.cat([bbox, sim.reshape(1)])
        if cfg.variant == "no_object_image":
            return torch.cat([text, bbox])
        crop = model.crop_encoder(crops=torch.from_numpy(g.obj_crop[k : k + 1]))[0]
        return torch.cat([bbox, crop]) if cfg.variant == "no_object_label" else torch.cat([text, bbox, crop])

    obj_emb = {k: model.object_embed(object_input(k)) for k in range(g.n_objects)}
    place_out, obj_out = {}, {}
    if not cfg.uses_message_passing:
        for i, v in emb.items():
            place_out[i] = float(model.place_head(v * target))
        for k, v in obj_emb.items():
            obj_out[k] = float(model.object_head(v * target))
        return place_out, obj_out

    def visit(node: int, start: torch.Tensor) -> None:
        if g.place_level[node] < SHELF:
            kids = [c for c in range(g.n_places) if g.place_parent[c] == node]
            kid_vecs = [emb[c] for c in kids]
        else:
            kids = [k for k in range(g.n_objects) if g.obj_shelf[k] == node]
            kid_vecs = [obj_emb[k] for k in kids]
        msgs = [model.edge(torch.cat([start, v])) for v in kid_vecs]
        final = 0.5 * start + 0.5 * torch.stack(msgs).mean(0) if msgs else start
        place_out[node] = float(model.place_head(final * target))
        for c, m in zip(kids, msgs):
            if g.place_level[node] < SHELF:
                visit(c, m)
            else:
                obj_out[c] = float(model.object_head(m * target))

    for r in range(g.n_places):
        if g.place_level[r] == ROOM:
            visit(r, emb[r])
    return place_out, obj_out


@pytest.mark.parametrize("variant,box_area", [(v, False) for v in VARIANTS] + [("hms", True), ("no_object_image", True)])
def test_batched_forward_equals_per_graph_loop(variant, box_area):
    """The batched model against the plain loop; with ``box_area`` (beyond the paper) each
    object's relative area is over its own shelf's detections, in its own graph."""
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    graphs = [random_graph(rng, f"g{i}") for i in range(5)]
    assert any(len(g.shelf_objects(s)) == 0 for g in graphs for s in g.level(SHELF)), "cover empty shelves"
    assert any(len(g.shelf_objects(s)) == 1 for g in graphs for s in g.level(SHELF)), "cover one-object shelves"
    model = HMSModel(ModelConfig(variant=variant, image_size=32, box_area=box_area)).eval()
    b = collate(graphs, [full_graph(g, i, "t") for i, g in enumerate(graphs)], model.crops, image_size=32)
    with torch.no_grad():
        s = model(b)
        p_off = o_off = 0
        for g in graphs:
            ref_p, ref_o = reference_logits(model, g)
            assert len(ref_p) == g.n_places and len(ref_o) == g.n_objects
            got_p = s.place_logits[p_off : p_off + g.n_places].numpy()
            got_o = s.obj_logits[o_off : o_off + g.n_objects].numpy()
            np.testing.assert_allclose(got_p, [ref_p[i] for i in range(g.n_places)], rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(got_o, [ref_o[k] for k in range(g.n_objects)], rtol=1e-4, atol=1e-5)
            p_off += g.n_places
            o_off += g.n_objects


@pytest.mark.parametrize("variant,box_area", [(v, False) for v in VARIANTS] + [(v, True) for v in VARIANTS])
def test_shapes_every_variant(variant, box_area):
    rng = np.random.default_rng(2)
    graphs = [random_graph(rng, f"g{i}") for i in range(3)]
    cfg = ModelConfig(variant=variant, image_size=32, box_area=box_area)
    model = HMSModel(cfg).train()
    b = collate(graphs, [full_graph(g, i, "t") for i, g in enumerate(graphs)], model.crops, image_size=32)
    x = model.object_inputs(b)
    assert x.shape == (sum(g.n_objects for g in graphs), HMSModel.object_input_dim(cfg))
    s = model(b)
    assert s.place_logits.shape == (sum(g.n_places for g in graphs),)
    assert s.obj_logits.shape == (sum(g.n_objects for g in graphs),)
    (s.place_logits.sum() + s.obj_logits.sum()).backward()  # every variant's graph is differentiable
    assert model.place_embed[0].weight.grad is not None


@pytest.mark.parametrize("backbone", ["small", "resnet18", "efficientnet_lite0"])
def test_every_backbone_codes_crops_and_learns(backbone):
    """Each backbone (the paper's ResNet-18 from scratch, EfficientNet-Lite0 with its ImageNet
    weights, the small CNN) with the paper's 256-d head: one code per crop, gradients reaching
    the backbone's first layer, and a whole HMS model built on it."""
    from hms.learning.backbones import make_backbone

    torch.manual_seed(0)
    net = make_backbone(backbone, image_size=64, pretrained=backbone == "efficientnet_lite0")
    x = torch.randn(3, 3, 64, 64)
    feats = net(x)
    assert feats.shape == (3, net.out_dim)
    model = HMSModel(ModelConfig(backbone=backbone, image_size=64), pretrained=False).train()
    codes = model.crop_encoder(crops=torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8))
    assert codes.shape == (3, 256) and len(torch.unique(codes, dim=0)) == 3
    codes.sum().backward()
    first = next(p for p in model.crop_encoder.backbone.parameters())
    assert first.grad is not None and first.grad.abs().sum() > 0


def test_frozen_backbone_trains_only_the_head():
    cfg = ModelConfig(backbone="efficientnet_lite0", frozen_backbone=True)
    model = HMSModel(cfg, pretrained=False).train()
    enc = model.crop_encoder
    assert not enc.backbone.training and all(not p.requires_grad for p in enc.backbone.parameters())
    assert all(p.requires_grad for p in enc.head.parameters())
    pooled = torch.randn(3, enc.feature_dim)
    assert enc(features=pooled).shape == (3, 256)
    crops = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    assert enc(crops=crops).shape == (2, 256)  # the search's new crops go through the backbone


def test_config_refusals_name_the_key():
    with pytest.raises(ConfigError, match=r"model\.backbone.*'vgg16'"):
        ModelConfig(backbone="vgg16").validate()
    with pytest.raises(ConfigError, match=r"model\.text_encoder.*'word2vec'"):
        ModelConfig(text_encoder="word2vec").validate()
    with pytest.raises(ConfigError, match=r"model\.variant"):
        ModelConfig(variant="ours").validate()
    with pytest.raises(ConfigError, match=r"model\.frozen_backbone"):
        ModelConfig(backbone="small", frozen_backbone=True).validate()
    with pytest.raises(ConfigError, match=r"model\.backbone"):
        HMSModel(ModelConfig(backbone="vgg16"))
    with pytest.raises(ConfigError, match=r"training\.device"):
        TrainConfig(device="tpu").validate()
    from hms.learning.backbones import make_backbone
    from hms.learning.text import make_encoder

    with pytest.raises(ConfigError, match=r"model\.backbone"):
        make_backbone("resnet50")
    with pytest.raises(ConfigError, match=r"model\.text_encoder"):
        make_encoder("fasttext")


def test_cuda_refused_when_absent(monkeypatch):
    from hms.learning.train import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"training\.device.*cuda"):
        resolve_device("cuda")
    assert resolve_device("cpu").type == "cpu"


def test_cosine_and_volume():
    a = np.array([[1, 0], [0, 2], [0, 0]], np.float32)
    np.testing.assert_allclose(cosine(a, np.array([1, 0], np.float32)), [1, 0, 0])
    g = random_graph(np.random.default_rng(3), "g")
    v = normalised_volume(g, None, 0.0)
    c = g.place_level == CONTAINER
    assert v[c].max() == pytest.approx(1.0) and (v[~c] == 1.0).all()
    vj = normalised_volume(g, np.random.default_rng(0), 0.1)
    assert not np.allclose(vj[c], v[c]) and (np.abs(vj[c] / v[c] - 1) <= 0.1 + 1e-6).all()


def _sample(graph: int, places: list[float], objects: list[float]) -> GraphSample:
    return GraphSample(graph, "t", np.arange(len(places)), np.array(places, np.float32), np.arange(len(objects)),
                       np.array(objects, np.float32), None)


def test_table1_accuracy_and_bootstrap():
    samples = [_sample(g, [1, 0, 1, 0], [1, 0]) for g in range(10)]
    perfect = [SampleScores(np.array([0.9, 0.1, 0.8, 0.2]), np.array([0.7, 0.3])) for _ in samples]
    row = table1_accuracy(samples, perfect)
    assert (row.container.value, row.container.low, row.container.high) == (1.0, 1.0, 1.0)
    assert row.container.nodes == 40 and row.container.graphs == 10 and row.object.nodes == 20
    # half the graphs all wrong: 50%, with an interval that contains it and is not a point
    mixed = [SampleScores(np.array([0.9, 0.1, 0.8, 0.2]) if g % 2 else np.array([0.1, 0.9, 0.2, 0.8]),
                          np.array([0.7, 0.3])) for g in range(10)]
    row = table1_accuracy(samples, mixed, seed=1)
    assert row.container.value == 0.5 and row.container.low < 0.5 < row.container.high
    assert row == table1_accuracy(samples, mixed, seed=1)  # seeded
    assert bootstrap_accuracy(np.zeros(3), np.zeros(3)) is None  # nothing scored
    # seeded: the same seed the same interval, another seed another (graphs of many sizes)
    rng = np.random.default_rng(0)
    total = rng.integers(1, 40, size=50)
    correct = rng.binomial(total, 0.7)
    a, b, c = (bootstrap_accuracy(correct, total, seed=s) for s in (4, 4, 5))
    assert a == b and (a.low, a.high) != (c.low, c.high)
    assert a.low < a.value < a.high and a.value == pytest.approx(correct.sum() / total.sum())


def test_a_crop_sequence_cuts_the_batches_of_one_concatenation():
    """The frozen backbone's feature pass reads the crops of every graph in batches without
    concatenating them: each slice holds what the same slice of the concatenation holds."""
    import numpy as np
    import torch

    from hms.learning.backbones import CropSequence

    rng = np.random.default_rng(0)
    parts = [rng.integers(0, 255, (n, 4, 4, 3), dtype=np.uint8) for n in (3, 0, 7, 1, 32, 5)]
    whole = torch.from_numpy(np.concatenate(parts))
    seq = CropSequence(parts)
    assert len(seq) == len(whole) == 48
    for batch in (1, 4, 32, 100):
        for i in range(0, len(whole), batch):
            assert torch.equal(seq[i : i + batch], whole[i : i + batch]), (batch, i)
    assert len(CropSequence([])) == 0 and len(CropSequence([])[0:32]) == 0


def test_box_area_is_refused_when_not_a_bool_and_stored_only_when_on():
    with pytest.raises(ConfigError, match="model.box_area"):
        ModelConfig(box_area="yes").validate()
    assert "box_area" not in ModelConfig().to_dict()
    assert ModelConfig(box_area=True).validate().to_dict()["box_area"] is True


def test_crops_are_normalised_in_place_to_the_floats_of_the_plain_formula():
    """``normalise_crops`` works in place on its float copy of the batch (no two more float32
    copies of it): the same floats, bit for bit, as ``(x / 255 - mean) / std`` written out, in
    channels-last memory, and the caller's uint8 crops untouched."""
    from hms.learning.backbones import IMAGENET_MEAN, IMAGENET_STD, normalise_crops

    crops = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (37, 64, 64, 3), dtype=np.uint8))
    before = crops.clone()
    x = crops.permute(0, 3, 1, 2).float() / 255.0
    plain = (x - torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)) / torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    got = normalise_crops(crops)
    assert got.dtype == torch.float32 and got.shape == (37, 3, 64, 64)
    assert got.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(got, plain)
    assert torch.equal(crops, before)


def test_model_scores_give_the_freed_heap_back_after_every_batch(monkeypatch):
    """Table I's scoring trims the heap after each batch: on ``paper`` a training process grew
    from ~0.7 to ~1.2 GB in the evaluation alone, each batch's freed buffers kept and fragmented
    (docs/BENCHMARKS.md). The scores are those of an untrimmed run."""
    import hms.learning.evaluate as evaluate
    from hms.learning.sampler import Sampler

    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    graphs = [random_graph(rng, f"g{i}") for i in range(7)]
    model = HMSModel(ModelConfig(image_size=32)).eval()
    samples = Sampler(graphs, "test", 0).evaluation(1)
    monkeypatch.setattr(evaluate, "trim_heap", lambda: True)
    untrimmed = evaluate.model_scores(model, graphs, samples, graphs_per_batch=2)
    calls = []
    monkeypatch.setattr(evaluate, "trim_heap", lambda: calls.append(1) or True)
    trimmed = evaluate.model_scores(model, graphs, samples, graphs_per_batch=2)
    assert len(calls) == -(-len(samples) // 2) > 1  # once per batch
    assert all(np.array_equal(a.places, b.places) and np.array_equal(a.objects, b.objects)
               for a, b in zip(trimmed, untrimmed, strict=True))
