"""The dataset directory (``runs/<profile>/dataset``) as the learning code reads it.

Everything here takes the dataset directory, not a profile, so a model can be trained on a copy
of a dataset anywhere (a snapshot, a test's temporary run). Layer files are found through each
shelf's ``render.layers`` path, relative to the dataset directory's parent (``runs/<profile>/``).
"""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from hms.core.io import read_json
from hms.world.scene_graph import House, Shelf

SPLITS = ("train", "test")


@dataclass(frozen=True)
class DatasetInfo:
    """Which data a model was trained on: the profile's name and a digest of every scene graph
    file (a checkpoint trained on another profile or another version of the data is refused)."""

    profile: str
    fingerprint: str


def load_split(dataset_dir: Path, split: str) -> list[House]:
    """The scene graphs of ``split`` in the index's order, with targets and observations."""
    return list(iter_split(dataset_dir, split))


def iter_split(dataset_dir: Path, split: str) -> Iterator[House]:
    """:func:`load_split` one scene graph at a time: for a reader that needs each only once."""
    dataset_dir = Path(dataset_dir)
    index = read_json(dataset_dir / "index.json")
    for row in index[split]:
        yield House.from_dict(read_json(dataset_dir / split / row["file"]))


class SplitHouses:
    """The scene graphs of ``split``, read from disk one at a time on every pass over them: for
    a reader that goes over a split a few times without holding it. A training process held
    both of ``paper``'s splits as objects: 0.3 GB, most of which the allocator kept after they
    were let go (measured, 2026-12-21)."""

    def __init__(self, dataset_dir: Path, split: str) -> None:
        self.dataset_dir, self.split = Path(dataset_dir), split

    def __iter__(self) -> Iterator[House]:
        return iter_split(self.dataset_dir, self.split)


def dataset_info(dataset_dir: Path) -> DatasetInfo:
    """The profile name from ``index.json`` and a sha256 over it and every scene graph file."""
    dataset_dir = Path(dataset_dir)
    index_path = dataset_dir / "index.json"
    index = read_json(index_path)
    h = hashlib.sha256(index_path.read_bytes())
    for split in SPLITS:
        for row in index.get(split, []):
            h.update((dataset_dir / split / row["file"]).read_bytes())
    return DatasetInfo(profile=str(index.get("profile", "")), fingerprint=h.hexdigest()[:16])


def layers_path(dataset_dir: Path, shelf: Shelf) -> Path:
    """The shelf's layer file (depth layers and start crops)."""
    if not shelf.render:
        raise ValueError(f"shelf {shelf.id} has no render entry: materialise the renders asset first")
    return Path(dataset_dir).parent / shelf.render["layers"]


def load_start_crops(path: Path) -> dict[str, np.ndarray]:
    """The stored crops of a layer file (objects detected at the start), without reading its
    layers: only the two members are decompressed (a tenth of the file's time)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            if "crop_ids" not in f.files:
                return {}
            ids, crops = f["crop_ids"], f["crops"]
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist: materialise the renders asset first") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path} is corrupt ({e}); delete it and rerun to regenerate") from None
    return {str(i): c for i, c in zip(ids, crops)}
