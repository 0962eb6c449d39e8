"""Many scene graphs as one set of index tensors (PyTorch-Geometric style).

A :class:`GraphBatch` concatenates the place nodes (rooms, containers, shelves) of every graph in
it, with each node's parent as a global index, and the detected objects of the shelves a sample
asks for, with each object's shelf as a global index: the model runs over it with scatter
operations, never a Python loop over nodes. The volumes are normalised (and jittered, in
training) here, since the jitter is drawn per batch.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from hms.learning.features import CONTAINER, GraphFeatures
from hms.learning.sampler import GraphSample


@dataclass
class GraphBatch:
    target_text: torch.Tensor  # (G, T): each graph's target description vector
    place_x: torch.Tensor  # (P, T + 1): label vector ++ normalised volume
    place_level: torch.Tensor  # (P,) int64
    place_parent: torch.Tensor  # (P,) int64 global place index; -1 for rooms
    place_graph: torch.Tensor  # (P,) int64
    obj_text: torch.Tensor  # (O, T): class label vector
    obj_bbox: torch.Tensor  # (O, 4)
    obj_target_sim: torch.Tensor  # (O,) cosine of the label vector and the target vector
    obj_shelf: torch.Tensor  # (O,) int64 global place index
    obj_graph: torch.Tensor  # (O,) int64
    obj_crops: torch.Tensor | None  # (O, S, S, 3) uint8
    obj_pooled: torch.Tensor | None  # (O, F): a frozen backbone's cached features
    place_samples: torch.Tensor  # (K,) global place indices with a label
    place_labels: torch.Tensor  # (K,)
    obj_samples: torch.Tensor  # (M,) global object indices with a label
    obj_labels: torch.Tensor  # (M,)
    #: (O, C) crop embeddings already computed (the search keeps one per detection, so a step
    #: runs the message passing, not the CNN); None: the model encodes the crops
    obj_codes: torch.Tensor | None = None

    @property
    def n_graphs(self) -> int:
        return len(self.target_text)

    def to(self, device) -> "GraphBatch":
        return GraphBatch(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(device))
                             for f in fields(self)})


def cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cosine of ``a`` (N, T) with ``b`` (T,); 0 where a vector is zero."""
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b)
    return np.where((na > 0) & (nb > 0), a @ b / np.maximum(na * nb, 1e-12), 0.0).astype(np.float32)


def normalised_volume(g: GraphFeatures, rng: np.random.Generator | None, jitter: float) -> np.ndarray:
    """Containers: AABB volume (times U(1 - jitter, 1 + jitter) when ``rng`` is given) / the
    largest container volume of the graph; rooms and shelves 1.0."""
    is_c = g.place_level == CONTAINER
    vol = np.ones(g.n_places, dtype=np.float32)
    if is_c.any():
        v = g.place_volume[is_c].astype(np.float64)
        top = v.max()
        if rng is not None and jitter > 0:
            v = v * rng.uniform(1.0 - jitter, 1.0 + jitter, size=len(v))
        vol[is_c] = v / top if top > 0 else 1.0
    return vol


def collate(graphs: list[GraphFeatures], samples: list[GraphSample], crops: str = "images",
            rng: np.random.Generator | None = None, jitter: float = 0.0, image_size: int = 64) -> GraphBatch:
    """One batch of ``samples`` (each a graph with its target and sampled nodes).

    ``crops``: "images" (uint8 crops for a trainable CNN), "pooled" (a frozen backbone's cached
    features) or "none" (variants without images). A sample whose ``shelves`` is None expands
    every shelf (all detected objects: the search's full scoring)."""
    target, px, plevel, pparent, pgraph = [], [], [], [], []
    otext, obbox, osim, oshelf, ograph, ocrop, opool = [], [], [], [], [], [], []
    ps, pl, os_, ol = [], [], [], []
    p_off = o_off = 0
    for gi, s in enumerate(samples):
        g = graphs[s.graph]
        t = g.targets[s.target].text
        target.append(t)
        px.append(np.concatenate([g.place_text, normalised_volume(g, rng, jitter)[:, None]], axis=1))
        plevel.append(g.place_level)
        pparent.append(np.where(g.place_parent >= 0, g.place_parent + p_off, -1))
        pgraph.append(np.full(g.n_places, gi, dtype=np.int64))
        keep = np.arange(g.n_objects) if s.shelves is None else np.nonzero(np.isin(g.obj_shelf, s.shelves))[0]
        local = np.full(g.n_objects, -1, dtype=np.int64)
        local[keep] = np.arange(len(keep)) + o_off
        otext.append(g.obj_text[keep])
        obbox.append(g.obj_bbox[keep])
        osim.append(cosine(g.obj_text[keep], t))
        oshelf.append(g.obj_shelf[keep] + p_off)
        ograph.append(np.full(len(keep), gi, dtype=np.int64))
        if crops == "images" and len(keep):
            ocrop.append(g.obj_crop[keep])
        if crops == "pooled" and len(keep):
            opool.append(g.obj_pooled[keep])
        ps.append(s.places + p_off)
        pl.append(s.place_labels)
        if len(s.objects) and (local[s.objects] < 0).any():
            raise ValueError(f"{g.house_id}: a sampled object is not on an expanded shelf")
        os_.append(local[s.objects])
        ol.append(s.object_labels)
        p_off += g.n_places
        o_off += len(keep)

    def cat(xs, dtype, shape=(0,)):
        return torch.from_numpy(np.concatenate(xs).astype(dtype, copy=False)) if xs else torch.zeros(shape)

    T = len(target[0]) if target else 0
    n_obj = o_off
    obj_crops = obj_pooled = None
    if crops == "images":
        obj_crops = (torch.from_numpy(np.concatenate(ocrop)) if ocrop
                     else torch.zeros((0, image_size, image_size, 3), dtype=torch.uint8))
    elif crops == "pooled":
        F = next((g.obj_pooled.shape[1] for g in graphs if g.obj_pooled is not None), 0)
        # kept as float16 (hms.learning.train), read as float32: the same values
        obj_pooled = torch.from_numpy(np.concatenate(opool).astype(np.float32)) if opool else torch.zeros((0, F))
    elif crops != "none":
        raise ValueError(f"crops must be images, pooled or none, not {crops!r}")
    return GraphBatch(
        target_text=torch.from_numpy(np.stack(target).astype(np.float32)),
        place_x=cat(px, np.float32, (0, T + 1)),
        place_level=cat(plevel, np.int64),
        place_parent=cat(pparent, np.int64),
        place_graph=cat(pgraph, np.int64),
        obj_text=cat(otext, np.float32, (0, T)).reshape(n_obj, T),
        obj_bbox=cat(obbox, np.float32, (0, 4)).reshape(n_obj, 4),
        obj_target_sim=cat(osim, np.float32),
        obj_shelf=cat(oshelf, np.int64),
        obj_graph=cat(ograph, np.int64),
        obj_crops=obj_crops,
        obj_pooled=obj_pooled,
        place_samples=cat(ps, np.int64),
        place_labels=cat(pl, np.float32),
        obj_samples=cat(os_, np.int64),
        obj_labels=cat(ol, np.float32),
    )
