"""Parametric storage furniture: fridges, cabinets, shelves and pantries built from boxes.

The paper needs each container's volume and shelves; a parametric model gives both exactly and
can be built in pybullet for settling and rendering. Variants (size, proportions, materials) are
data in ``assets/containers.yaml``.

Frames. Container frame: origin at the centre of the floor of the outer box, x to the right,
y towards the back, z up; the open front faces -y. Shelf frame: origin at the centre of the top
surface of a shelf board (centre of the interior width and depth), same axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hms.core.errors import ConfigError
from hms.core.yaml_file import load_yaml

if TYPE_CHECKING:
    from hms.world.scene_graph import Shelf

CONTAINER_LABELS = ("fridge", "cabinet", "shelves", "pantry")
SLOT_NAMES = ("lower_shelf", "middle_shelf", "upper_shelf")


@dataclass(frozen=True)
class ShelfGeometry:
    """The free box above one shelf board, in the shelf frame."""

    width: float  # interior width (x)
    depth: float  # interior depth (y)
    clearance: float  # free height above the board (z)
    thickness: float  # board and wall thickness
    board_z: float  # board top above the container floor

    @property
    def area(self) -> float:
        return self.width * self.depth


@dataclass(frozen=True)
class ContainerModel:
    label: str
    variant: str
    width: float
    depth: float
    height: float
    thickness: float
    slots: tuple[tuple[str, float], ...]  # (slot name, board top z), ascending
    carcass: tuple[float, float, float, float]
    interior: tuple[float, float, float, float]
    board: tuple[float, float, float, float]

    @property
    def model_id(self) -> str:
        return f"{self.label}/{self.variant}"

    @property
    def volume(self) -> float:
        return self.width * self.depth * self.height

    def slot_names(self) -> list[str]:
        return [s for s, _ in self.slots]

    def shelf(self, slot: str) -> ShelfGeometry:
        zs = dict(self.slots)
        if slot not in zs:
            raise KeyError(f"{self.model_id} has no slot {slot!r} (has {', '.join(zs)})")
        z = zs[slot]
        above = [v for _, v in self.slots if v > z]
        ceiling = (min(above) - self.thickness) if above else (self.height - self.thickness)
        t = self.thickness
        return ShelfGeometry(
            width=self.width - 2 * t, depth=self.depth - t, clearance=ceiling - z, thickness=t, board_z=z
        )


def load_container_models(path: Path) -> dict[str, list[ContainerModel]]:
    """Read and validate ``containers.yaml``: label -> variants."""
    data = load_yaml(path).get("containers")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a 'containers' mapping of label -> list of variants")
    out: dict[str, list[ContainerModel]] = {}
    for label, variants in data.items():
        if label not in CONTAINER_LABELS:
            raise ConfigError(f"{path}: containers.{label}: unknown container label (use {', '.join(CONTAINER_LABELS)})")
        if not isinstance(variants, list) or not variants:
            raise ConfigError(f"{path}: containers.{label}: needs a non-empty list of variants")
        models = []
        for i, v in enumerate(variants):
            key = f"containers.{label}[{i}]"
            try:
                slots = tuple(sorted(((str(k), float(z)) for k, z in v["slots"].items()), key=lambda s: s[1]))
                m = ContainerModel(
                    label=label,
                    variant=str(v["variant"]),
                    width=float(v["width"]),
                    depth=float(v["depth"]),
                    height=float(v["height"]),
                    thickness=float(v["thickness"]),
                    slots=slots,
                    carcass=tuple(float(c) for c in v["carcass"]),
                    interior=tuple(float(c) for c in v["interior"]),
                    board=tuple(float(c) for c in v["board"]),
                )
            except (KeyError, TypeError, ValueError, AttributeError) as e:
                raise ConfigError(f"{path}: {key}: missing or malformed field ({e})") from None
            extra = set(v) - {"variant", "width", "depth", "height", "thickness", "slots", "carcass", "interior", "board"}
            if extra:
                raise ConfigError(f"{path}: {key}: unknown key(s) {sorted(extra)}")
            for name, _ in m.slots:
                if name not in SLOT_NAMES:
                    raise ConfigError(f"{path}: {key}.slots.{name}: unknown slot (use {', '.join(SLOT_NAMES)})")
            if min(m.width, m.depth, m.height, m.thickness) <= 0:
                raise ConfigError(f"{path}: {key}: sizes must be positive")
            for name, _ in m.slots:
                if m.shelf(name).clearance < 0.12:
                    raise ConfigError(f"{path}: {key}.slots.{name}: less than 12 cm clearance above the board")
            models.append(m)
        out[label] = models
    missing = set(CONTAINER_LABELS) - set(out)
    if missing:
        raise ConfigError(f"{path}: no variants for container label(s) {sorted(missing)}")
    return out


def bay_parts(geom: ShelfGeometry) -> list[tuple[str, tuple[float, float, float], tuple[float, float, float]]]:
    """(name, half extents, centre) of the boxes around one shelf, in the shelf frame."""
    t = geom.thickness
    w, d, h = geom.width, geom.depth, geom.clearance
    return [
        ("board", (w / 2 + t, d / 2, t / 2), (0.0, 0.0, -t / 2)),
        ("left", (t / 2, d / 2, h / 2 + t), (-w / 2 - t / 2, 0.0, h / 2)),
        ("right", (t / 2, d / 2, h / 2 + t), (w / 2 + t / 2, 0.0, h / 2)),
        ("back", (w / 2 + t, t / 2, h / 2 + t), (0.0, d / 2 + t / 2, h / 2)),
        ("ceiling", (w / 2 + t, d / 2, t / 2), (0.0, 0.0, h + t / 2)),
    ]


def build_shelf_bay(p, geom: ShelfGeometry, colours: ContainerModel | None = None, client: int = 0,
                    visual: bool = False) -> list[int]:
    """Create one static shelf bay in a pybullet world (board, side walls, back, ceiling).

    Objects are placed in the shelf frame, so the board's top surface is the plane z = 0. One
    static body per part, so each can carry its own material when rendered (``visual=True``).
    Returns the body ids. ``p`` is the pybullet module (passed in to keep imports local).
    """
    rgba = {"board": (0.7, 0.55, 0.4, 1.0), "left": (0.75, 0.6, 0.45, 1.0), "right": (0.75, 0.6, 0.45, 1.0),
            "back": (0.8, 0.66, 0.5, 1.0), "ceiling": (0.7, 0.55, 0.4, 1.0)}
    if colours is not None:
        rgba = {"board": colours.board, "left": colours.interior, "right": colours.interior,
                "back": colours.interior, "ceiling": colours.board}
    parts = bay_parts(geom)
    if not visual:  # physics only: one compound static body is cheaper to simulate than five
        col = p.createCollisionShapeArray([p.GEOM_BOX] * len(parts), halfExtents=[he for _, he, _ in parts],
                                          collisionFramePositions=[c for _, _, c in parts], physicsClientId=client)
        return [p.createMultiBody(0, col, -1, physicsClientId=client)]
    bodies = []
    for name, he, centre in parts:
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=list(rgba[name]), physicsClientId=client) if visual else -1
        bodies.append(p.createMultiBody(0, col, vis, basePosition=centre, physicsClientId=client))
    return bodies


def shelf_geometry(shelf: "Shelf") -> ShelfGeometry:
    """The geometry of a stored shelf (``hms.world.scene_graph.Shelf``), as settling and rendering take it."""
    return ShelfGeometry(
        width=shelf.width, depth=shelf.depth, clearance=shelf.clearance, thickness=shelf.thickness, board_z=shelf.board_z
    )
