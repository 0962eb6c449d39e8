"""The search environment: one test scene graph, what the agent sees, and what each action costs.

Definitions:

- Places are keyed as the featuriser keys them: ``r0`` (a room), ``r0/c3`` (a container),
  ``r0/c3/s2`` (a shelf). At the start the agent knows every room, the containers of each room
  (label and volume) and the shelves of each container; it knows no object.
- Actions, one each (the paper's count; the authors' ``eval_search.py`` counts the same):
  ``enter_room`` (a room), ``open_container`` (a container of the room it is in), ``look_shelf``
  (a shelf of the container it has open: reveals the detector's output for that shelf as it is
  now), ``remove_object`` (an object the detector reports on the shelf it looks at).
- The detector reports every object with at least ``min_visible`` of its pixels visible (0.7 in
  the paper): its class label, the box of its visible pixels and a crop. Visibility after
  removals comes from the shelf's depth layers (:class:`hms.vision.observe.ShelfView`), never from a new
  render. An object detected for the first time gets its crop cut from the composite of the
  objects still on the shelf; an object detected before keeps its first crop (the detector's
  picture of it) and gets its current box.
- The episode ends when the target is detectable on the shelf the agent looks at (after a look
  or a removal): the target is found.
- A restart pass keeps removed objects removed; entering a room again, opening a container
  again and looking at a shelf again count again, as in the authors' evaluation.
- Anything else is an :class:`InvalidAction`, never a silent no-op: an unknown node, a container
  outside the current room, a shelf outside the open container, removing an object that is not
  detected now (hidden, already removed, on another shelf), any action after the episode ended.

``version`` counts the changes of the observed graph (a shelf seen for the first time, a
removal): scores computed on the observed graph are recomputed only when it changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hms.learning.data import layers_path
from hms.learning.features import CONTAINER, ROOM, SHELF, ObjectDetection, place_rows
from hms.vision.observe import ShelfView, square_crop
from hms.vision.render import ShelfLayers
from hms.world.scene_graph import House, ObjectInstance, Shelf

ACTION_KINDS = ("enter_room", "open_container", "look_shelf", "remove_object")


class InvalidAction(ValueError):
    """An action the agent cannot take in the current state."""


@dataclass(frozen=True)
class Action:
    """One counted action."""

    step: int  # 1-based: the action count after it
    kind: str  # one of ACTION_KINDS
    node: str  # place key, or the object's id
    label: str  # room or container label, "shelf", or the object's class label
    score: float | None  # the policy's score of the node when it was chosen


@dataclass
class ShelfData:
    """What the environment reads of one shelf, once per house (shared by its episodes)."""

    shelf: Shelf
    layers: ShelfLayers
    view: ShelfView
    start_crops: dict[str, np.ndarray]
    #: ``render.crops: closeup``: every object's close-up, its image whenever it is detected
    closeups: dict[str, np.ndarray] = field(default_factory=dict)


class HouseData:
    """A test house and its shelves' layers, loaded on first use and kept for every episode
    (policy pair) run on the house."""

    def __init__(self, house: House, dataset_dir: Path, min_visible: float = 0.7,
                 occluder_min_fraction: float = 0.02) -> None:
        if not house.target:
            raise ValueError(f"{house.id}: no target (not a test scene graph of the dataset split)")
        self.house = house
        self.dataset_dir = Path(dataset_dir)
        self.min_visible = min_visible
        self.occluder_min_fraction = occluder_min_fraction
        rows, _ = place_rows(house)
        self.keys = [r[0] for r in rows]
        self.level = {r[0]: r[1] for r in rows}
        self.label = {r[0]: r[3] for r in rows}
        self.volume = {r[0]: r[4] for r in rows}
        self.parent = {r[0]: (None if r[2] < 0 else rows[r[2]][0]) for r in rows}
        self.children: dict[str, list[str]] = {k: [] for k in self.keys}
        for k, p in self.parent.items():
            if p is not None:
                self.children[p].append(k)
        self.shelves: dict[str, Shelf] = {}
        self.objects: dict[str, ObjectInstance] = {}
        self.object_shelf: dict[str, str] = {}
        for r in house.rooms:
            for c in r.containers:
                for s in c.shelves:
                    key = f"{r.id}/{c.id}/{s.id}"
                    self.shelves[key] = s
                    for o in s.objects:
                        self.objects[o.id] = o
                        self.object_shelf[o.id] = key
        if house.target not in self.objects:
            raise ValueError(f"{house.id}: target {house.target} is not an object of the house")
        self.target = self.objects[house.target]
        self.target_shelf = self.object_shelf[house.target]
        self._data: dict[str, ShelfData] = {}
        #: what the house's episodes compute alike, by what it depends on (the shelf state, a
        #: model and its text vectors): the detector's output per shelf state here, the models' codes and
        #: scores (:class:`hms.search.policies.ModelScores`). Pure functions of their keys, so
        #: an episode's result is the same with or without the episodes before it.
        self.memo: dict[tuple, object] = {}

    @property
    def rooms(self) -> list[str]:
        return [k for k in self.keys if self.level[k] == ROOM]

    def target_path(self) -> tuple[str, str, str]:
        """The keys of the target's room, container and shelf."""
        shelf = self.target_shelf
        container = self.parent[shelf]
        return self.parent[container], container, shelf

    def shelf_data(self, key: str) -> ShelfData:
        if key not in self._data:
            from hms.vision.layers import load_shelf_files

            shelf = self.shelves[key]
            layers, crops, closeups = load_shelf_files(layers_path(self.dataset_dir, shelf))
            self._data[key] = ShelfData(shelf, layers, ShelfView(layers, self.min_visible, self.occluder_min_fraction),
                                        crops, closeups)
        return self._data[key]

    def detected(self, key: str, removed: frozenset) -> list[tuple[str, tuple]]:
        """(object id, visible box) of what the detector reports on shelf ``key`` after
        ``removed``, in its order."""
        memo_key = ("detected", key, removed)
        if memo_key not in self.memo:
            view = self.shelf_data(key).view
            boxes = ((oid, view.visible_bbox(oid, removed)) for oid in view.detected(removed))
            self.memo[memo_key] = [(oid, bbox) for oid, bbox in boxes if bbox is not None]
        return self.memo[memo_key]

    def first_detected(self, key: str, sequence: tuple[str, ...]) -> list[tuple[str, tuple]]:
        """What the detector reports on shelf ``key`` for the first time once ``sequence`` has
        been removed in that order: reported now and at none of the states before (the
        sequence's prefixes). In any episode that removes ``sequence``, these objects get their
        first crop here."""
        memo_key = ("first_detected", key, sequence)
        if memo_key not in self.memo:
            before = {oid for k in range(len(sequence)) for oid, _ in self.detected(key, frozenset(sequence[:k]))}
            self.memo[memo_key] = [(oid, b) for oid, b in self.detected(key, frozenset(sequence)) if oid not in before]
        return self.memo[memo_key]

    def crops(self, key: str, removed: frozenset, wanted: list[tuple[str, tuple]], size: int,
              scale: float) -> list[np.ndarray]:
        """The detector's picture of each (object id, box) of ``wanted`` on shelf ``key`` after
        ``removed``: its close-up (``render.crops: closeup``), its stored start crop when nothing
        is removed (the renders stage cut it from the same composite), else the square around
        its box in the composite of the objects still on the shelf."""
        sd = self.shelf_data(key)
        out: list[np.ndarray] = []
        rgb = None
        for oid, bbox in wanted:
            if oid in sd.closeups:
                out.append(sd.closeups[oid])
            elif not removed and oid in sd.start_crops:
                out.append(sd.start_crops[oid])
            else:
                memo_key = ("crop", key, removed, oid, size, scale)
                if memo_key not in self.memo:
                    if rgb is None:
                        rgb, _, _ = sd.layers.composite([o for o in sd.layers.objects if o not in removed])
                    self.memo[memo_key] = square_crop(rgb, bbox, size, scale)
                out.append(self.memo[memo_key])
        return out


@dataclass
class SearchEnv:
    """The state of one episode over a :class:`HouseData` (see the module docstring)."""

    data: HouseData
    crop_size: int = 64
    crop_scale: float = 1.2
    actions: list[Action] = field(default_factory=list)
    removed: dict[str, set[str]] = field(default_factory=dict)  # shelf key -> removed object ids
    found: bool = False
    version: int = 0
    room: str | None = None  # where the agent is
    container: str | None = None
    shelf: str | None = None
    #: called with (env, action) after every action has taken effect (the episode logs listen)
    listeners: list = field(default_factory=list)
    _detections: dict[str, list[ObjectDetection]] = field(default_factory=dict)  # looked-at shelves, now
    _crops: dict[str, np.ndarray] = field(default_factory=dict)  # object id -> its first crop
    _sequence: dict[str, list[str]] = field(default_factory=dict)  # shelf key -> removed ids, in order
    #: object id -> its shelf's removal sequence when it was first detected (its first crop's)
    first_seen: dict[str, tuple[str, ...]] = field(default_factory=dict)
    #: shelf key -> how many times its detections changed (scores of a shelf are recomputed
    #: only when its own detections change)
    shelf_version: dict[str, int] = field(default_factory=dict)

    # --- what the agent knows ------------------------------------------------------------------

    @property
    def house(self) -> House:
        return self.data.house

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    def children(self, key: str) -> list[str]:
        return list(self.data.children[key])

    def detections(self, shelf: str) -> list[ObjectDetection] | None:
        """The detector's output on ``shelf`` as the agent last saw it; None if never looked at."""
        return self._detections.get(shelf)

    def observed(self) -> dict[str, list[ObjectDetection]]:
        """Per shelf id, the detections the agent has seen (none for shelves not looked at): the
        featuriser's ``observed``."""
        return {self.data.shelves[k].id: list(self._detections.get(k, [])) for k in self.data.shelves}

    def object_label(self, object_id: str) -> str:
        return self.data.objects[object_id].class_label

    # --- actions -----------------------------------------------------------------------------

    def _act(self, kind: str, node: str, label: str, score: float | None) -> None:
        if self.found:
            raise InvalidAction(f"{kind} {node}: the episode is over (the target was found)")
        self.actions.append(Action(len(self.actions) + 1, kind, node, label, None if score is None else float(score)))

    def _place(self, key: str, level: int) -> None:
        if self.data.level.get(key) != level:
            what = ("room", "container", "shelf")[level]
            raise InvalidAction(f"{key!r} is not a {what} of {self.house.id}")

    def enter_room(self, key: str, score: float | None = None) -> None:
        self._place(key, ROOM)
        self._act("enter_room", key, self.data.label[key], score)
        self.room, self.container, self.shelf = key, None, None
        self._notify()

    def open_container(self, key: str, score: float | None = None) -> None:
        self._place(key, CONTAINER)
        if self.data.parent[key] != self.room:
            raise InvalidAction(f"open_container {key}: not in the current room ({self.room})")
        self._act("open_container", key, self.data.label[key], score)
        self.container, self.shelf = key, None
        self._notify()

    def look_shelf(self, key: str, score: float | None = None) -> list[ObjectDetection]:
        self._place(key, SHELF)
        if self.data.parent[key] != self.container:
            raise InvalidAction(f"look_shelf {key}: not in the open container ({self.container})")
        self._act("look_shelf", key, self.data.label[key], score)
        self.shelf = key
        if key not in self._detections:
            self._detections[key] = self._detect(key)
            self.version += 1
        self._check_found()
        self._notify()
        return list(self._detections[key])

    def remove_object(self, object_id: str, score: float | None = None) -> list[ObjectDetection]:
        if self.shelf is None:
            raise InvalidAction(f"remove_object {object_id}: not looking at a shelf")
        if object_id not in {d.id for d in self._detections[self.shelf]}:
            why = ("already removed" if object_id in self.removed.get(self.shelf, set()) else
                   "not on this shelf" if self.data.object_shelf.get(object_id) != self.shelf else "not detected now")
            raise InvalidAction(f"remove_object {object_id} on {self.shelf}: {why}")
        self._act("remove_object", object_id, self.object_label(object_id), score)
        self.removed.setdefault(self.shelf, set()).add(object_id)
        self._sequence.setdefault(self.shelf, []).append(object_id)
        self._detections[self.shelf] = self._detect(self.shelf)
        self.version += 1
        self._check_found()
        self._notify()
        return list(self._detections[self.shelf])

    def _notify(self) -> None:
        for listener in self.listeners:
            listener(self, self.actions[-1])

    # --- the simulated detector ---------------------------------------------------------------

    def _detect(self, key: str) -> list[ObjectDetection]:
        removed = frozenset(self.removed.get(key, set()))
        found = self.data.detected(key, removed)
        new = [(oid, bbox) for oid, bbox in found if oid not in self._crops]
        sequence = tuple(self._sequence.get(key, ()))
        for (oid, _), crop in zip(new, self.data.crops(key, removed, new, self.crop_size, self.crop_scale)):
            self._crops[oid] = crop
            self.first_seen[oid] = sequence
        self.shelf_version[key] = self.shelf_version.get(key, 0) + 1
        return [ObjectDetection(oid, bbox, self._crops[oid]) for oid, bbox in found]

    def removal_sequence(self, key: str) -> tuple[str, ...]:
        """The objects removed from shelf ``key`` so far, in order: with the shelf, what its
        detections (boxes and first crops) depend on."""
        return tuple(self._sequence.get(key, ()))

    def target_visibility(self) -> float:
        sd = self.data.shelf_data(self.data.target_shelf)
        return sd.view.visibility(self.data.target.id, frozenset(self.removed.get(self.data.target_shelf, set())))

    def _check_found(self) -> None:
        if self.shelf == self.data.target_shelf and any(d.id == self.data.target.id for d in self._detections[self.shelf]):
            self.found = True
