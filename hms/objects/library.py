"""The object library interface: one catalogue entry per object model, whatever its source.

Sources (procedural shapes for tests and CI; real scanned and modelled meshes in a later stage)
all produce :class:`ObjectModel` entries with the same files: a visual mesh in metres (Z up,
centred on the centre of mass of its collision hull), a convex collision mesh, an optional
texture, and a table of stable resting poses with probabilities. The library is stored as
``library.json`` beside the mesh files.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

from hms.core.io import atomic_write_text, read_json
from hms.world.scene_graph import dumps


def normalise_description(text: str) -> str:
    """How descriptions are compared: case and runs of whitespace do not count."""
    return " ".join(text.lower().split())


def duplicate_descriptions(models) -> dict[str, list[str]]:
    """Descriptions (normalised) that more than one model has, each with the ids sharing it.

    The target is given to the search only as its description, so each must name one model."""
    ids: dict[str, list[str]] = defaultdict(list)
    for m in models:
        ids[normalise_description(m.description)].append(m.id)
    return {d: sorted(v) for d, v in sorted(ids.items()) if len(v) > 1}


@dataclass(frozen=True)
class StablePose:
    """A resting orientation on a horizontal plane, applied to the model frame."""

    orientation: tuple[float, float, float, float]  # quaternion x, y, z, w
    probability: float
    #: the model's own up axis points up (how a person would stand it on a shelf)
    upright: bool = False
    #: size of the model's hull in this pose (x across the shelf, y into it, z up), unscaled, m
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def footprint(self) -> float:
        return self.size[0] * self.size[1]


@dataclass(frozen=True)
class ObjectModel:
    id: str
    category: str
    class_label: str  # what the simulated detector reports
    description: str  # the target text, e.g. "red tin of tomato soup"
    source: str  # procedural | libero | ycb | sweethome3d | ...
    licence: str
    visual_mesh: str  # path relative to the library directory
    collision_mesh: str
    texture: str | None
    extents: tuple[float, float, float]  # axis-aligned size of the model in metres (model frame)
    volume: float  # m^3 of the convex collision hull
    stable_poses: tuple[StablePose, ...]
    procedural: bool = False
    variant_of: str | None = None  # recoloured/rescaled copy of another model: not distinct
    notes: str = ""

    @staticmethod
    def from_dict(d: dict) -> "ObjectModel":
        d = dict(d)
        d["extents"] = tuple(d["extents"])
        d["stable_poses"] = tuple(
            StablePose(tuple(s["orientation"]), float(s["probability"]), bool(s["upright"]), tuple(s["size"]))
            for s in d["stable_poses"]
        )
        return ObjectModel(**d)


@dataclass
class ObjectLibrary:
    root: Path
    models: list[ObjectModel] = field(default_factory=list)
    #: models that could not be imported: id -> reason
    skipped: dict[str, str] = field(default_factory=dict)

    FILE = "library.json"

    def __post_init__(self) -> None:
        self._by_id = {m.id: m for m in self.models}

    def __len__(self) -> int:
        return len(self.models)

    def get(self, model_id: str) -> ObjectModel:
        try:
            return self._by_id[model_id]
        except KeyError:
            raise KeyError(f"object model {model_id!r} is not in the library at {self.root}") from None

    def by_category(self) -> dict[str, list[ObjectModel]]:
        out: dict[str, list[ObjectModel]] = defaultdict(list)
        for m in self.models:
            out[m.category].append(m)
        return dict(out)

    def path(self, rel: str) -> Path:
        return self.root / rel

    def save(self) -> Path:
        path = self.root / self.FILE
        atomic_write_text(
            path,
            dumps({"models": [asdict(m) for m in sorted(self.models, key=lambda m: m.id)], "skipped": self.skipped}),
        )
        return path

    @classmethod
    def load(cls, root: Path) -> "ObjectLibrary":
        root = Path(root)
        data = read_json(root / cls.FILE)
        try:
            models = [ObjectModel.from_dict(m) for m in data["models"]]
        except (KeyError, TypeError) as e:
            raise ValueError(f"{root / cls.FILE} is not an object library ({e}); rebuild it") from None
        return cls(root=root, models=models, skipped=dict(data.get("skipped", {})))

    def check_covers(self, categories: set[str], where: str) -> None:
        """Raise a clear error when a category used by the priors has no model."""
        from hms.core.errors import ConfigError

        have = self.by_category()
        missing = sorted(c for c in categories if not have.get(c))
        if missing:
            raise ConfigError(
                f"{where}: categor{'y' if len(missing) == 1 else 'ies'} {', '.join(missing)} "
                f"{'has' if len(missing) == 1 else 'have'} no object models in the library at {self.root} "
                "(add models to the catalogue or change the priors)"
            )


@lru_cache(maxsize=8192)
def model_file(root: Path, rel: str) -> str:
    """``str(library.path(rel))`` for a library at ``root`` (cached: a path join per object and
    per proposal adds up over a profile)."""
    return str(root / rel)


def collision_file(library: ObjectLibrary, model: ObjectModel) -> str:
    return model_file(library.root, model.collision_mesh)
