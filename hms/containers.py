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

from hms.config import ConfigError, load_yaml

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


def build_shelf_bay(p, geom: ShelfGeometry, colours: ContainerModel | None = None, client: int = 0) -> int:
    """Create one static shelf bay in a pybullet world (board, side walls, back, ceiling).

    Objects are placed in the shelf frame, so the board's top surface is the plane z = 0.
    Returns the body id. ``p`` is the pybullet module (passed in to keep imports local).
    """
    t = geom.thickness
    w, d, h = geom.width, geom.depth, geom.clearance
    # (half extents, centre) per part, in the shelf frame
    parts = [
        ((w / 2 + t, d / 2, t / 2), (0.0, 0.0, -t / 2)),  # board
        ((t / 2, d / 2, h / 2 + t), (-w / 2 - t / 2, 0.0, h / 2)),  # left wall
        ((t / 2, d / 2, h / 2 + t), (w / 2 + t / 2, 0.0, h / 2)),  # right wall
        ((w / 2 + t, t / 2, h / 2 + t), (0.0, d / 2 + t / 2, h / 2)),  # back
        ((w / 2 + t, d / 2, t / 2), (0.0, 0.0, h + t / 2)),  # ceiling (next board or roof)
    ]
    rgba = [(0.7, 0.55, 0.4, 1.0)] * 5
    if colours is not None:
        rgba = [colours.board, colours.interior, colours.interior, colours.interior, colours.board]
    col = p.createCollisionShapeArray(
        [p.GEOM_BOX] * len(parts),
        halfExtents=[he for he, _ in parts],
        collisionFramePositions=[c for _, c in parts],
        physicsClientId=client,
    )
    vis = p.createVisualShapeArray(
        [p.GEOM_BOX] * len(parts),
        halfExtents=[he for he, _ in parts],
        visualFramePositions=[c for _, c in parts],
        physicsClientId=client,
    )
    body = p.createMultiBody(0, col, vis, physicsClientId=client)
    p.changeVisualShape(body, -1, rgbaColor=list(rgba[0]), physicsClientId=client)
    return body
