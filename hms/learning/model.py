"""The HMS network: neural message passing down a 3D scene graph (Kurenkov et al., ICRA 2021).

Read top to bottom:

1. Embed every node to D = 100 (two FC+ReLU layers): places (rooms, containers, shelves) from
   label vector ++ volume, objects from their features (which depend on the variant, see
   :meth:`HMSModel.object_inputs`), the target from its description vector. Every text vector is
   first multiplied by ``config.text_scale`` (1, the paper's, unless a profile says otherwise).
2. Pass messages one level at a time, rooms -> containers -> shelves -> objects. At each level
   every child gets a message from its parent, ``edge(parent, child)`` (an FC+ReLU net on the
   concatenation, 2D -> D -> D); the parent's final vector is ``0.5 * parent + 0.5 * mean of its
   children's messages``; each child's message is its starting vector at the next level. So a
   room's score sees its containers, a container's its shelves, a shelf's its objects, and an
   object's vector carries its shelf's, container's and room's context. A node without children
   in the batch keeps its vector. :meth:`HMSModel.place_context` runs the rooms' and
   containers' levels, :meth:`HMSModel.score` the shelves' (its objects) and step 3: a place's
   final vector never depends on objects outside its own shelf, which the search uses to score
   only the shelf whose detections changed (:class:`hms.search.policies.ModelScores`).
3. Score: the node's vector times the target's (element-wise) -> 100 -> 100 -> 1, one head for
   places and one for objects. The forward returns logits; ``sigmoid`` gives the paper's output
   (training uses BCE on logits: the same loss, numerically safer).

Variants (``ModelConfig.variant``): ``hms``; ``no_message_passing`` (each node classified from
its own embedding); ``no_object_label`` and ``no_object_image`` (an object's label vector, or its
crop, left out); ``context_vector`` (an object is bbox ++ the cosine of its label vector and the
target's: 5 numbers). Beyond the paper, ``config.box_area`` adds two numbers to any
variant's object row: the box's size and its area relative to its shelf's other detections.

Message passing is written as PyTorch Geometric writes it (message, aggregate, update) over
index tensors of a :class:`~hms.learning.batch.GraphBatch`: many graphs at once, a Python loop
over the three levels only.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from hms.learning.backbones import CropEncoder
from hms.learning.batch import GraphBatch
from hms.learning.config import ModelConfig
from hms.learning.features import CONTAINER, ROOM, SHELF


def mlp(*sizes: int, last_relu: bool = True) -> nn.Sequential:
    """Linear layers of the given sizes with ReLU after each (after the last unless told)."""
    layers: list[nn.Module] = []
    for k, (a, b) in enumerate(zip(sizes, sizes[1:])):
        layers.append(nn.Linear(a, b))
        if last_relu or k < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def scatter_mean(values: torch.Tensor, index: torch.Tensor, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean of ``values`` rows per ``index`` (``size`` groups), and the count per group."""
    total = values.new_zeros((size, values.shape[1])).index_add_(0, index, values)
    count = values.new_zeros(size).index_add_(0, index, torch.ones_like(index, dtype=values.dtype))
    return total / count.clamp(min=1).unsqueeze(1), count


@dataclass
class PlaceContext:
    """The place nodes after message passing down to the shelves (:meth:`HMSModel.place_context`)."""

    target: torch.Tensor  # (G, D) each graph's embedded target
    place: torch.Tensor  # (P, D) each place's vector entering the next level (shelves: their container's message)
    final: torch.Tensor  # (P, D) rooms' and containers' final vectors; shelves' before their objects


@dataclass
class Scores:
    place_logits: torch.Tensor  # (P,) every place node of the batch
    obj_logits: torch.Tensor  # (O,) every object of the batch


class HMSModel(nn.Module):
    def __init__(self, config: ModelConfig, pretrained: bool = True) -> None:
        """``pretrained=False`` skips reading ImageNet weights (a checkpoint will overwrite them)."""
        super().__init__()
        config.validate()
        self.config = config
        T, D = config.text_dim, config.embed_dim
        self.crop_encoder = (
            CropEncoder(config.backbone, config.image_size, config.crop_dim, config.head_dropout,
                        frozen=config.frozen_backbone, pretrained=pretrained)
            if config.uses_images else None
        )
        self.place_embed = mlp(T + 1, D, D)
        self.object_embed = mlp(self.object_input_dim(config), D, D)
        self.target_embed = mlp(T, D, D)
        self.edge = mlp(2 * D, D, D)
        self.place_head = mlp(D, D, D, 1, last_relu=False)
        self.object_head = mlp(D, D, D, 1, last_relu=False)

    @staticmethod
    def object_input_dim(config: ModelConfig) -> int:
        T, C = config.text_dim, config.crop_dim
        own = {"hms": T + 4 + C, "no_message_passing": T + 4 + C, "no_object_label": 4 + C,
               "no_object_image": T + 4, "context_vector": 5}[config.variant]
        return own + (2 if config.box_area else 0)

    @property
    def crops(self) -> str:
        """What a batch must carry for this model: crop images, cached pooled features, or none."""
        if self.crop_encoder is None:
            return "none"
        return "pooled" if self.config.frozen_backbone else "images"

    def object_inputs(self, b: GraphBatch) -> torch.Tensor:
        """Each object's input row: its own features, and with ``config.box_area`` its box's size
        and relative area on its shelf (:meth:`box_sizes`)."""
        own = self.own_object_inputs(b)
        return torch.cat([own, self.box_sizes(b)], 1) if self.config.box_area else own

    @staticmethod
    def box_sizes(b: GraphBatch) -> torch.Tensor:
        """(O, 2): sqrt(w * h) of each visible box, and its area min-max normalised over the
        detections of its shelf (1 where they are all the same size, as ``largest`` ranks)."""
        area = b.obj_bbox[:, 2] * b.obj_bbox[:, 3]
        P = len(b.place_x)
        lo = area.new_full((P,), float("inf")).scatter_reduce(0, b.obj_shelf, area, "amin")[b.obj_shelf]
        hi = area.new_full((P,), float("-inf")).scatter_reduce(0, b.obj_shelf, area, "amax")[b.obj_shelf]
        span = hi - lo
        rel = torch.where(span > 1e-12, (area - lo) / span.clamp(min=1e-12), torch.ones_like(area))
        return torch.stack([area.clamp(min=0).sqrt(), rel], 1)

    def own_object_inputs(self, b: GraphBatch) -> torch.Tensor:
        """Each object's own input row (never a shelf-wide one)."""
        v = self.config.variant
        if v == "context_vector":
            return torch.cat([b.obj_bbox, b.obj_target_sim.unsqueeze(1)], 1)
        if v == "no_object_image":
            return torch.cat([self.scaled(b.obj_text), b.obj_bbox], 1)
        crop = b.obj_codes if b.obj_codes is not None else self.crop_encoder(crops=b.obj_crops, features=b.obj_pooled)
        if v == "no_object_label":
            return torch.cat([b.obj_bbox, crop], 1)
        return torch.cat([self.scaled(b.obj_text), b.obj_bbox, crop], 1)

    def scaled(self, text: torch.Tensor) -> torch.Tensor:
        """Text vectors times ``config.text_scale`` (1, the paper's: unchanged)."""
        s = self.config.text_scale
        return text if s == 1.0 else text * s

    def place_inputs(self, b: GraphBatch) -> torch.Tensor:
        """Each place's label vector (scaled) ++ its volume."""
        if self.config.text_scale == 1.0:
            return b.place_x
        T = self.config.text_dim
        return torch.cat([self.scaled(b.place_x[:, :T]), b.place_x[:, T:]], 1)

    # --- message passing: message, aggregate, update ------------------------------------------

    def message(self, parent: torch.Tensor, child: torch.Tensor) -> torch.Tensor:
        """Each child's new vector, from its parent's and its own."""
        return self.edge(torch.cat([parent, child], 1))

    def aggregate(self, messages: torch.Tensor, parent_index: torch.Tensor, n_parents: int):
        return scatter_mean(messages, parent_index, n_parents)

    def update(self, parent: torch.Tensor, mean_message: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        return torch.where(count.unsqueeze(1) > 0, 0.5 * parent + 0.5 * mean_message, parent)

    def place_context(self, b: GraphBatch) -> PlaceContext:
        """Steps 1-2 down to the shelves: everything the objects do not change. Rooms' and
        containers' final vectors see only the places below them, so a search that sees new
        objects on a shelf recomputes :meth:`score` for that shelf alone."""
        target = self.target_embed(self.scaled(b.target_text))  # (G, D)
        place = self.place_embed(self.place_inputs(b))  # (P, D): starting vectors
        final = place  # the vectors the heads classify
        if self.config.uses_message_passing:
            P = len(place)
            for level in (ROOM, CONTAINER):  # children are the places one level down
                child = torch.nonzero(b.place_level == level + 1).squeeze(1)
                parent_of_child = b.place_parent[child]
                msg = self.message(place[parent_of_child], place[child])
                mean_msg, count = self.aggregate(msg, parent_of_child, P)
                at_level = (b.place_level == level).unsqueeze(1)
                final = torch.where(at_level, self.update(place, mean_msg, count), final)
                place = place.index_copy(0, child, msg)  # children start the next level from here
        return PlaceContext(target, place, final)

    def score(self, ctx: PlaceContext, b: GraphBatch) -> Scores:
        """The last level (shelves -> objects) and the heads, over ``b``'s objects: every
        object of the batch, or one shelf's (the search, :class:`hms.search.policies.ModelScores`)."""
        obj = self.object_embed(self.object_inputs(b))  # (O, D)
        final = ctx.final
        if self.config.uses_message_passing:
            msg = self.message(ctx.place[b.obj_shelf], obj)
            mean_msg, count = self.aggregate(msg, b.obj_shelf, len(ctx.place))
            at_level = (b.place_level == SHELF).unsqueeze(1)
            final = torch.where(at_level, self.update(ctx.place, mean_msg, count), final)
            obj = msg
        place_logits = self.place_head(final * ctx.target[b.place_graph]).squeeze(1)
        obj_logits = self.object_head(obj * ctx.target[b.obj_graph]).squeeze(1)
        return Scores(place_logits, obj_logits)

    def forward(self, b: GraphBatch) -> Scores:
        return self.score(self.place_context(b), b)
