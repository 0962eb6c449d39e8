"""The one featuriser: scene graph -> arrays, used by training, evaluation and the search.

Per node, as the paper (section 3 of the design notes):

- room, container, shelf ("place" nodes): the label's text vector ++ a normalised volume
  (containers: AABB volume, times U(0.9, 1.1) in training only, / the largest in the graph;
  rooms and shelves 1.0). The volume is applied when a batch is built (:mod:`hms.learning.batch`),
  since the jitter is drawn per batch.
- object: the detector's class-label text vector ++ the bounding box of its visible pixels
  (normalised centre x, y and width, height, from the dataset) ++ the CNN embedding of its 64 px
  crop (computed by the model; here the crop, or a frozen backbone's cached pooled feature).
- target: the text vector of its description.

Only detected objects are in the observed graph (the detector reports nothing else). Each keeps
its own row: the authors' code gave every object of a shelf the same vector in two variants.

:class:`GraphFeatures` holds one house featurised once (the static part); a batch gathers rows
from several. For the search, :func:`detect_objects` gives the detections and crops of a shelf
after any set of removals, and :func:`featurise_house` takes them in place of the start's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from hms.learning.crops import detected_ids
from hms.learning.data import layers_path, load_start_crops
from hms.learning.text import SHELF_TEXT, TextVectors
from hms.vision.observe import ShelfView, square_crop
from hms.vision.render import ShelfLayers
from hms.world.scene_graph import House, ObjectInstance, Shelf

ROOM, CONTAINER, SHELF = 0, 1, 2  # place levels


@dataclass
class TargetInfo:
    """What the sampler needs about one possible target."""

    path: tuple[int, int, int]  # place indices of its room, container and shelf
    occluders: np.ndarray  # object indices of the detected objects that occlude it
    text: np.ndarray  # (T,) its description's vector


@dataclass
class ObjectDetection:
    """One detected object of a shelf: visible-pixel bbox (normalised cx, cy, w, h) and crop."""

    id: str
    bbox: tuple[float, float, float, float]
    crop: np.ndarray | None = None  # (S, S, 3) uint8


@dataclass
class GraphFeatures:
    """One scene graph as arrays. Places are ordered rooms, then containers, then shelves."""

    house_id: str
    place_keys: list[str]  # r0, r0/c3, r0/c3/s2
    place_level: np.ndarray  # (P,) int64: ROOM, CONTAINER, SHELF
    place_parent: np.ndarray  # (P,) int64 place index of the parent, -1 for rooms
    place_text: np.ndarray  # (P, T) float32
    place_volume: np.ndarray  # (P,) float32: AABB volume of containers (m^3), 0 elsewhere
    obj_ids: list[str]  # detected objects
    obj_shelf: np.ndarray  # (O,) int64 place index of the object's shelf
    obj_text: np.ndarray  # (O, T) float32: class label
    obj_bbox: np.ndarray  # (O, 4) float32
    #: (O, S, S, 3) uint8: an array, or the graph's rows of a crop store (read when indexed)
    obj_crop: np.ndarray | None = None
    obj_pooled: np.ndarray | None = None  # (O, F) float16: a frozen backbone's pooled features
    obj_labels: list[str] = field(default_factory=list)  # (O,) the detector's class labels
    targets: dict[str, TargetInfo] = field(default_factory=dict)
    target: str | None = None  # the test split's target
    candidate_targets: list[str] = field(default_factory=list)  # the training split's targets

    @property
    def n_places(self) -> int:
        return len(self.place_keys)

    @property
    def n_objects(self) -> int:
        return len(self.obj_ids)

    def children(self, place: int) -> np.ndarray:
        """Place indices of the children of a room or container."""
        return np.nonzero(self.place_parent == place)[0]

    def shelf_objects(self, shelf: int) -> np.ndarray:
        """Object indices of a shelf's detected objects."""
        return np.nonzero(self.obj_shelf == shelf)[0]

    def level(self, level: int) -> np.ndarray:
        return np.nonzero(self.place_level == level)[0]


def place_rows(house: House) -> tuple[list, dict[int, int]]:
    """(key, level, parent index, label, volume) of every place, rooms first, then containers,
    then shelves; and each node's index by ``id(node)``."""
    rows: list[tuple[str, int, int, str, float]] = []
    index: dict[int, int] = {}

    def add(node, key: str, level: int, parent, label: str, volume: float) -> None:
        index[id(node)] = len(rows)
        rows.append((key, level, -1 if parent is None else index[id(parent)], label, volume))

    for r in house.rooms:
        add(r, r.id, ROOM, None, r.label, 0.0)
    for r in house.rooms:
        for c in r.containers:
            add(c, f"{r.id}/{c.id}", CONTAINER, r, c.label, float(np.prod(c.size)))  # AABB volume
    for r in house.rooms:
        for c in r.containers:
            for s in c.shelves:
                add(s, f"{r.id}/{c.id}/{s.id}", SHELF, c, SHELF_TEXT, 0.0)
    return rows, index


def _start_detections(shelf: Shelf, dataset_dir: Path | None, with_crops: bool) -> list[ObjectDetection]:
    """The detector's output at the start, as the dataset stores it (boxes; crops from the layer file)."""
    objects = {o.id: o for o in shelf.objects}
    dets = [ObjectDetection(i, tuple(objects[i].bbox)) for i in detected_ids(shelf)]
    if with_crops and dets:
        if dataset_dir is None:
            raise ValueError("featurise_house: crops need the dataset directory")
        stored = load_start_crops(layers_path(dataset_dir, shelf))
        for d in dets:
            d.crop = stored[d.id]
    return dets


def target_name(o: ObjectInstance, target_text: str = "description", read_category=None) -> str:
    """The text a model reads for target ``o``: its description (the paper's task); its category
    (``target_text="category"``, a bound beyond the paper); or the category its description
    implies (``"inferred_category"``, beyond the paper: ``read_category(description)``, the
    training targets' nearest-centroid classifier, :class:`hms.learning.ceilings.DescriptionClassifier`)."""
    if target_text == "description":
        return o.description
    if target_text == "category":
        return o.category
    if target_text == "inferred_category":
        if read_category is None:
            raise ValueError("target_text inferred_category needs the description classifier (read_category)")
        return read_category(o.description)
    raise ValueError(f"target_text must be description, category or inferred_category, not {target_text!r}")


def featurise_house(house: House, text: TextVectors, dataset_dir: Path | None = None, with_crops: bool = True,
                    observed: dict[str, list[ObjectDetection]] | None = None,
                    targets: list[str] | None = None, target_text: str = "description",
                    read_category=None) -> GraphFeatures:
    """Featurise ``house`` once.

    ``with_crops`` reads each detected object's start crop from the shelf's layer file under
    ``dataset_dir`` (not needed by the no-image variants). ``observed`` replaces, per shelf id,
    the start's detections (ids, boxes, crops): the search's view after removals. ``targets`` are
    the objects to describe as possible targets (default: the test target and the training
    candidates), each by :func:`target_name` (``target_text``, ``read_category``)."""
    places, index = place_rows(house)
    obj_ids, obj_shelf, obj_labels, obj_bbox, crops = [], [], [], [], []
    path: dict[str, tuple[int, int, int]] = {}  # every object (detected or not) -> its places
    objects: dict[str, ObjectInstance] = {}
    for r in house.rooms:
        for c in r.containers:
            for s in c.shelves:
                si = index[id(s)]
                for o in s.objects:
                    path[o.id] = (index[id(r)], index[id(c)], si)
                    objects[o.id] = o
                dets = observed[s.id] if observed is not None and s.id in observed else \
                    _start_detections(s, dataset_dir, with_crops)
                for d in dets:
                    obj_ids.append(d.id)
                    obj_shelf.append(si)
                    obj_labels.append(objects[d.id].class_label)
                    obj_bbox.append(d.bbox)
                    if with_crops:
                        if d.crop is None:
                            raise ValueError(f"{house.id}/{s.id}/{d.id}: detection without a crop")
                        crops.append(d.crop)

    g = GraphFeatures(
        house_id=house.id,
        place_keys=[p[0] for p in places],
        place_level=np.array([p[1] for p in places], dtype=np.int64),
        place_parent=np.array([p[2] for p in places], dtype=np.int64),
        place_text=text.stack(p[3] for p in places),
        place_volume=np.array([p[4] for p in places], dtype=np.float32),
        obj_ids=obj_ids,
        obj_shelf=np.array(obj_shelf, dtype=np.int64),
        obj_text=text.stack(obj_labels),
        obj_bbox=np.array(obj_bbox, dtype=np.float32).reshape(-1, 4),
        obj_crop=np.stack(crops) if crops else None,
        obj_labels=obj_labels,
        target=house.target,
        candidate_targets=list(house.candidate_targets or []),
    )
    obj_index = {o: k for k, o in enumerate(obj_ids)}
    if targets is None:
        targets = ([house.target] if house.target else []) + list(house.candidate_targets or [])
    for t in dict.fromkeys(targets):
        occluders = [obj_index[o] for o in (objects[t].occluders or []) if o in obj_index]
        g.targets[t] = TargetInfo(path[t], np.array(occluders, dtype=np.int64), text[target_name(objects[t], target_text, read_category)])
    return g


def featurise_split(houses: Iterable[House], text: TextVectors, dataset_dir: Path | None,
                    with_crops: bool = True, crops=None,
                    target_text: str = "description", read_category=None) -> list[GraphFeatures]:
    """Every house of a split featurised. ``crops``: the split's crop store
    (:func:`hms.learning.crops.start_crops`), whose rows each graph then reads when a batch needs
    them instead of holding a copy read from the layer files."""
    if crops is None:
        return [featurise_house(h, text, dataset_dir, with_crops, target_text=target_text, read_category=read_category)
                for h in houses]
    out, k = [], 0
    for h in houses:
        g = featurise_house(h, text, None, with_crops=False, target_text=target_text, read_category=read_category)
        if g.n_objects:
            g.obj_crop = crops[k : k + g.n_objects]  # its rows of the store, read when a batch needs them
        k += g.n_objects
        out.append(g)
    if k != len(crops):
        raise ValueError(f"the crop store holds {len(crops)} crops where the houses have {k} detections")
    return out


# --- what the camera sees after removals (the search) --------------------------------------

def object_crop(layers: ShelfLayers, view: ShelfView, object_id: str, removed: frozenset = frozenset(),
                size: int = 64, scale: float = 1.2, rgb: np.ndarray | None = None) -> np.ndarray | None:
    """The crop of ``object_id`` when ``removed`` are taken off the shelf: the square around
    its visible pixels in the composite of the remaining objects, as the renders stage cuts the
    start crops (equal to the stored crop when nothing is removed). None if it is not visible."""
    bbox = view.visible_bbox(object_id, removed)
    if bbox is None:
        return None
    if rgb is None:
        rgb, _, _ = layers.composite([o for o in layers.objects if o not in removed])
    return square_crop(rgb, bbox, size, scale)


def detect_objects(layers: ShelfLayers, removed: frozenset = frozenset(), min_visible: float = 0.7,
                   occluder_min_fraction: float = 0.02, size: int = 64, scale: float = 1.2) -> list[ObjectDetection]:
    """The detections of a shelf after ``removed`` (ids, visible boxes, crops), for
    :func:`featurise_house`'s ``observed``."""
    view = ShelfView(layers, min_visible, occluder_min_fraction)
    rgb, _, _ = layers.composite([o for o in layers.objects if o not in removed])
    out = []
    for t in view.detected(frozenset(removed)):
        bbox = view.visible_bbox(t, frozenset(removed))
        if bbox is not None:
            out.append(ObjectDetection(t, bbox, square_crop(rgb, bbox, size, scale)))
    return out
