"""The 3D scene graph of one house: house -> rooms -> containers -> shelves -> objects.

Typed data classes, serialised to JSON with stable key order and rounded floats so that the same
inputs give byte-identical files. Poses are in the shelf frame (see ``hms.world.containers``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterator

FLOAT_DIGITS = 6


@dataclass
class Pose:
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # quaternion x, y, z, w

    @staticmethod
    def from_dict(d: dict) -> "Pose":
        return Pose(tuple(d["position"]), tuple(d["orientation"]))


@dataclass
class ObjectInstance:
    id: str
    model_id: str
    category: str
    class_label: str
    description: str
    side: str  # left | right | whole: the part of the shelf its category occupies
    scale: float  # multiplies the model's metric size
    pose: Pose | None = None  # settled pose in the shelf frame; None before placement
    # --- what the camera sees at the start (renders stage; None before) ---
    visibility: float | None = None  # visible pixels / pixels alone
    bbox: tuple[float, float, float, float] | None = None  # visible pixels: cx, cy, w, h, normalised
    pixels: int | None = None  # pixels when rendered alone
    detected: bool | None = None  # visibility >= the detector's threshold
    occluders: list[str] | None = None  # ids of objects in front of it
    removals: list[str] | None = None  # minimal removal sequence making it detectable

    @staticmethod
    def from_dict(d: dict) -> "ObjectInstance":
        d = dict(d)
        d["pose"] = Pose.from_dict(d["pose"]) if d.get("pose") else None
        return ObjectInstance(**d)


@dataclass
class Shelf:
    id: str
    slot: str  # lower_shelf | middle_shelf | upper_shelf
    categories: list[tuple[str, str]]  # (side, category)
    width: float
    depth: float
    clearance: float
    thickness: float
    board_z: float
    objects: list[ObjectInstance] = field(default_factory=list)
    #: settling report: attempts, resampled and dropped objects, verification result
    settle: dict | None = None
    #: render files (relative to runs/<profile>/) and camera
    render: dict | None = None

    @staticmethod
    def from_dict(d: dict) -> "Shelf":
        d = dict(d)
        d["categories"] = [tuple(c) for c in d["categories"]]
        d["objects"] = [ObjectInstance.from_dict(o) for o in d["objects"]]
        return Shelf(**d)


@dataclass
class Container:
    id: str
    prior: str  # the storage prior it was drawn from, e.g. kitchen_fridge
    label: str  # fridge | cabinet | shelves | pantry
    variant: str
    size: tuple[float, float, float]  # outer width, depth, height
    volume: float
    shelves: list[Shelf] = field(default_factory=list)

    @staticmethod
    def from_dict(d: dict) -> "Container":
        d = dict(d)
        d["size"] = tuple(d["size"])
        d["shelves"] = [Shelf.from_dict(s) for s in d["shelves"]]
        return Container(**d)


@dataclass
class Room:
    id: str
    label: str
    containers: list[Container] = field(default_factory=list)

    @staticmethod
    def from_dict(d: dict) -> "Room":
        return Room(id=d["id"], label=d["label"], containers=[Container.from_dict(c) for c in d["containers"]])


@dataclass
class House:
    id: str
    split: str  # train | test
    index: int
    seed: int
    rooms: list[Room] = field(default_factory=list)
    #: dataset split stage: the search target (test houses) and the objects that may be drawn as
    #: training targets (train houses: hidden, not held out)
    target: str | None = None
    candidate_targets: list[str] | None = None

    @staticmethod
    def from_dict(d: dict) -> "House":
        return House(
            id=d["id"], split=d["split"], index=d["index"], seed=d["seed"], rooms=[Room.from_dict(r) for r in d["rooms"]],
            target=d.get("target"), candidate_targets=d.get("candidate_targets"),
        )

    # --- traversal -------------------------------------------------------------------------
    def containers(self) -> Iterator[Container]:
        for r in self.rooms:
            yield from r.containers

    def shelves(self) -> Iterator[tuple[Container, Shelf]]:
        for c in self.containers():
            for s in c.shelves:
                yield c, s

    def objects(self) -> Iterator[ObjectInstance]:
        for _, s in self.shelves():
            yield from s.objects

    def counts(self) -> dict[str, int]:
        return {
            "rooms": len(self.rooms),
            "containers": sum(1 for _ in self.containers()),
            "shelves": sum(1 for _ in self.shelves()),
            "objects": sum(1 for _ in self.objects()),
        }


def _round(x):
    if isinstance(x, float):
        r = round(x, FLOAT_DIGITS)
        return 0.0 if r == 0 else r  # no "-0.0"
    if isinstance(x, (list, tuple)):
        return [_round(v) for v in x]
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    return x


def to_jsonable(obj) -> dict:
    return _round(asdict(obj))


def dumps(data, indent: int | None = 1) -> str:
    """Canonical JSON: sorted keys, rounded floats, trailing newline. ``indent=None`` writes one
    line with json's C encoder (~10x faster than indenting, which is pure Python): for the
    stages' shard files, read by programs; the per-scene-graph files stay indented."""
    if indent is None:
        return json.dumps(_round(data), sort_keys=True, separators=(",", ":")) + "\n"
    return json.dumps(_round(data), sort_keys=True, indent=indent) + "\n"


def write_houses(path: Path, houses: list[House], meta: dict) -> None:
    from hms.core.io import atomic_write_text

    atomic_write_text(path, dumps({"meta": meta, "houses": [asdict(h) for h in houses]}, indent=None))


def read_houses(path: Path) -> tuple[dict, list[House]]:
    from hms.core.io import read_json

    data = read_json(path)
    try:
        return data["meta"], [House.from_dict(h) for h in data["houses"]]
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a scene-graph shard ({e}); delete it and rerun to regenerate") from None
