"""Storage priors: which containers a house has, in which room, and what goes on each shelf.

Ported from the HMS authors' table (``assets/priors/{train,test}.yaml``). Train and test priors
differ (the test split adds rooms and three containers), as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hms.core.errors import ConfigError
from hms.core.paths import assets_dir
from hms.core.yaml_file import load_yaml

ROOMS = ("kitchen", "living_room", "bedroom", "bathroom", "closet", "garage")
SIDES = ("left", "right", "whole")


@dataclass(frozen=True)
class ShelfPrior:
    slot: str
    #: (side, category) pairs; side is left, right or whole
    categories: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class ContainerPrior:
    name: str
    label: str
    absent_prob: float
    rooms: tuple[tuple[str, float], ...]
    shelves: tuple[ShelfPrior, ...]


@dataclass(frozen=True)
class Priors:
    split: str
    path: Path
    containers: tuple[ContainerPrior, ...]

    def categories(self) -> set[str]:
        return {c for cp in self.containers for sp in cp.shelves for _, c in sp.categories}


def load_categories() -> dict[str, str]:
    """Category id -> class label text, from ``assets/categories.yaml``."""
    path = assets_dir() / "categories.yaml"
    data = load_yaml(path).get("categories")
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{path}: expected a non-empty 'categories' mapping")
    out = {}
    for k, v in data.items():
        if not isinstance(v, dict) or not isinstance(v.get("label"), str):
            raise ConfigError(f"{path}: categories.{k}: needs a 'label' string")
        out[str(k)] = v["label"]
    return out


def parse_priors(data: dict, path: Path, split: str, categories: set[str], container_models: dict) -> Priors:
    raw = data.get("containers")
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f"{path}: expected a non-empty 'containers' mapping")
    out = []
    for name, c in raw.items():
        key = f"containers.{name}"
        if not isinstance(c, dict):
            raise ConfigError(f"{path}: {key}: expected a mapping")
        extra = set(c) - {"label", "absent_prob", "rooms", "shelves"}
        if extra:
            raise ConfigError(f"{path}: {key}: unknown key(s) {sorted(extra)}")
        label = c.get("label")
        if label not in container_models:
            raise ConfigError(f"{path}: {key}.label: {label!r} is not a container label ({', '.join(container_models)})")
        ap = c.get("absent_prob")
        if not isinstance(ap, (int, float)) or not 0.0 <= ap <= 1.0:
            raise ConfigError(f"{path}: {key}.absent_prob: must be a probability in [0, 1], got {ap!r}")
        rooms = c.get("rooms")
        if not isinstance(rooms, dict) or not rooms:
            raise ConfigError(f"{path}: {key}.rooms: needs a mapping room -> probability")
        for r, pr in rooms.items():
            if r not in ROOMS:
                raise ConfigError(f"{path}: {key}.rooms.{r}: unknown room (use {', '.join(ROOMS)})")
            if not isinstance(pr, (int, float)) or pr < 0:
                raise ConfigError(f"{path}: {key}.rooms.{r}: probability must be >= 0, got {pr!r}")
        total = sum(rooms.values())
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(f"{path}: {key}.rooms: probabilities sum to {total:g}, not 1")
        shelves = c.get("shelves")
        if not isinstance(shelves, dict) or not shelves:
            raise ConfigError(f"{path}: {key}.shelves: needs a mapping slot -> categories")
        slot_names = {s for m in container_models[label] for s in m.slot_names()}
        sps = []
        for slot, sides in shelves.items():
            skey = f"{key}.shelves.{slot}"
            if slot not in slot_names:
                raise ConfigError(f"{path}: {skey}: {label} models have no slot {slot!r} ({', '.join(sorted(slot_names))})")
            if not isinstance(sides, dict) or not sides:
                raise ConfigError(f"{path}: {skey}: needs at least one of {', '.join(SIDES)}")
            pairs = []
            for side, cats in sides.items():
                if side not in SIDES:
                    raise ConfigError(f"{path}: {skey}.{side}: unknown side (use {', '.join(SIDES)})")
                if not isinstance(cats, list) or not cats:
                    raise ConfigError(f"{path}: {skey}.{side}: needs a non-empty list of categories")
                for cat in cats:
                    if cat not in categories:
                        raise ConfigError(f"{path}: {skey}.{side}: unknown category {cat!r} (see assets/categories.yaml)")
                    pairs.append((side, cat))
            if len(set(pairs)) != len(pairs) or len({c for _, c in pairs}) != len(pairs):
                raise ConfigError(f"{path}: {skey}: a category is listed twice")
            if "whole" in sides and len(sides) > 1:
                raise ConfigError(f"{path}: {skey}: 'whole' cannot be combined with 'left'/'right'")
            if not 1 <= len(pairs) <= 2:
                raise ConfigError(f"{path}: {skey}: a shelf holds 1-2 categories, got {len(pairs)}")
            sps.append(ShelfPrior(slot=slot, categories=tuple(pairs)))
        out.append(
            ContainerPrior(
                name=str(name),
                label=label,
                absent_prob=float(ap),
                rooms=tuple((r, float(v)) for r, v in rooms.items()),
                shelves=tuple(sps),
            )
        )
    return Priors(split=split, path=path, containers=tuple(out))


def load_priors(profile, split: str, container_models: dict | None = None) -> Priors:
    """Load the priors of a split (``train`` or ``test``) named by the profile."""
    from hms.world.containers import load_container_models

    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    rel = profile.generation.priors_train if split == "train" else profile.generation.priors_test
    path = assets_dir() / rel
    if container_models is None:
        container_models = load_container_models(assets_dir() / profile.generation.containers)
    return parse_priors(load_yaml(path), path, split, set(load_categories()), container_models)
