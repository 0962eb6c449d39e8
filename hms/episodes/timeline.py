"""One search episode, step by step: what both log formats are written from.

A :class:`Timeline` is captured while the evaluation searches (:class:`EpisodeRecorder` listens
to the environment's actions and to the procedure's decisions), so the logs show exactly what
the counted episode did. Step ``k`` is the state after the ``k``-th action:

- the action (kind, node, label, the policy's score of the node when it was chosen);
- ``place_scores``: the container policy's score of every room, container and shelf as it
  last computed them (a model's scores of the graph observed when it last ranked a level);
- where the agent is (room, container, shelf) and the nodes visited so far (the path);
- at a shelf: the detector's output after the action (ids, labels, boxes) and the object
  policy's scores of those detections at its next decision (none when the episode ended or
  the agent left the shelf), and the shelf as the agent sees it, JPEG-encoded, whenever it
  changed (a look, a removal).

Times: step ``k`` is logged at ``k`` seconds (a synthetic clock: the same episode gives the same
MCAP bytes).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

from hms.search.env import Action, HouseData, SearchEnv


@dataclass
class Detection:
    id: str
    label: str
    bbox: tuple[float, float, float, float]  # normalised cx, cy, w, h of the visible pixels


@dataclass
class Step:
    index: int
    action: Action
    room: str | None
    container: str | None
    shelf: str | None
    visited: list[str]  # place keys in the order first visited
    place_scores: dict[str, float]
    detections: list[Detection] | None = None  # at a shelf, after the action
    object_scores: dict[str, float] | None = None  # the object policy's, at its next decision
    image: bytes | None = None  # JPEG of the shelf when it changed
    found: bool = False


@dataclass
class Timeline:
    house: str
    target: str
    description: str
    target_shelf: str
    row: str
    column: str
    places: list[tuple[str, str, int, str | None]]  # key, label, level, parent key
    image_size: tuple[int, int]  # width, height of the shelf images
    target_extent: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)  # shelf -> target box
    steps: list[Step] = field(default_factory=list)
    found: bool = False

    @property
    def actions(self) -> int:
        return len(self.steps)

    @property
    def episode_id(self) -> str:
        return episode_id(self.house, self.row, self.column)


def episode_id(house: str, row: str, column: str) -> str:
    """The id a user names an episode by: ``<house>__<row>__<column>``."""
    return f"{house}__{row}__{column}"


def jpeg(rgb: np.ndarray, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality, optimize=False)
    return buf.getvalue()


class EpisodeRecorder:
    """Builds the :class:`Timeline` of one episode: pass :meth:`on_action` to the environment's
    ``listeners`` and :meth:`on_view` to :func:`~hms.search.procedure.run_search`."""

    def __init__(self, data: HouseData, policies, jpeg_quality: int = 75) -> None:
        self.data = data
        self.policies = policies
        self.quality = jpeg_quality
        places = [(k, data.label[k], data.level[k], data.parent[k]) for k in data.keys]
        sd = data.shelf_data(data.target_shelf)
        H, W = sd.layers.bay_depth.shape
        L = sd.layers.objects[data.target.id]
        h, w = L.depth.shape
        extent = ((L.x0 + w / 2) / W, (L.y0 + h / 2) / H, w / W, h / H)
        self.timeline = Timeline(data.house.id, data.target.id, data.target.description, data.target_shelf,
                                 policies.row, policies.column, places, (W, H), {data.target_shelf: extent})
        self._visited: list[str] = []

    def on_action(self, env: SearchEnv, action: Action) -> None:
        if action.kind != "remove_object" and action.node not in self._visited:
            self._visited.append(action.node)
        step = Step(action.step, action, env.room, env.container, env.shelf, list(self._visited),
                    self.policies.known_place_scores(), found=env.found)
        if env.shelf is not None and action.kind in ("look_shelf", "remove_object"):
            dets = env.detections(env.shelf) or []
            step.detections = [Detection(d.id, env.object_label(d.id), tuple(d.bbox)) for d in dets]
            sd = self.data.shelf_data(env.shelf)
            removed = env.removed.get(env.shelf, set())
            rgb, _, _ = sd.layers.composite([o for o in sd.layers.objects if o not in removed])
            step.image = jpeg(rgb, self.quality)
        self.timeline.steps.append(step)
        self.timeline.found = env.found

    def on_view(self, env: SearchEnv, shelf: str, detections, scores) -> None:
        if self.timeline.steps:
            self.timeline.steps[-1].object_scores = {d.id: float(s) for d, s in zip(detections, scores)}
