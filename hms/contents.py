"""What a profile's output *is*, independent of how the work was cut into shards.

Two runs of one profile and seed must give the same files whatever their worker count and
``generation.graphs_per_shard`` (docs/DATA.md). Most files are per house or per shelf and can be
compared byte for byte; a shard file groups several houses, so two shard sizes group them
differently. The comparison therefore takes:

- every file under the stage folders, by its path and sha256;
- shard files (``shard-*.json``) by their houses instead: one entry per house (its JSON's
  sha256) or, for the dataset stage, one per index row;
- not the per-shard records and timings (``*.files.json``, ``*.stats.json``: they list a shard's
  files and its seconds), nor Dagster's storage or the training and search stages.

Used by ``tests/test_determinism.py`` and ``benchmarks/determinism.py``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

#: the stage folders of the generation half, objects to dataset
GENERATION_FOLDERS = ("objects", "layouts", "placements", "renders", "dataset")


def sharding_free_contents(profile_root: Path, folders: tuple[str, ...] = GENERATION_FOLDERS) -> dict[str, str]:
    """``{entry: sha256 or JSON row}`` of the stage ``folders`` under ``runs/<profile>/``."""
    from hms.scene_graph import dumps, read_houses, to_jsonable

    out: dict[str, str] = {}
    for folder in folders:
        for p in sorted((profile_root / folder).rglob("*")):
            rel = p.relative_to(profile_root).as_posix()
            if not p.is_file() or p.name.endswith(".stats.json") or p.name.endswith(".files.json"):
                continue
            if p.name.startswith("shard-"):
                where = p.parent.relative_to(profile_root).as_posix()
                if where.startswith("dataset/"):  # a dataset shard: its houses' index rows
                    for row in json.loads(p.read_text())["houses"]:
                        out[f"{where}/row:{row['house']}"] = json.dumps(row, sort_keys=True)
                else:
                    for h in read_houses(p)[1]:
                        out[f"{where}/house:{h.id}"] = hashlib.sha256(dumps(to_jsonable(h)).encode()).hexdigest()
                continue
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def differences(a: dict[str, str], b: dict[str, str]) -> list[str]:
    """Entries missing on one side or different, sorted."""
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
