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

Two runs with the same sharding compare whole (:func:`run_contents`): every file of
``runs/<profile>/``, training and search included, byte for byte, except the few whose bytes
vary by their nature (:data:`INHERENTLY_VARYING`, each with its reason).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

#: the stage folders of the generation half, objects to dataset
GENERATION_FOLDERS = ("objects", "layouts", "placements", "renders", "dataset")


def sharding_free_contents(profile_root: Path, folders: tuple[str, ...] = GENERATION_FOLDERS) -> dict[str, str]:
    """``{entry: sha256 or JSON row}`` of the stage ``folders`` under ``runs/<profile>/``."""
    from hms.world.scene_graph import dumps, read_houses, to_jsonable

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


#: the files of a whole run (``runs/<profile>/``) whose bytes differ between two runs of the same
#: profile and seed by their nature, and why; every other file has the same bytes (docs/DATA.md)
INHERENTLY_VARYING: dict[str, str] = {
    "dagster/*": "Dagster's own instance: run ids, event logs and their timestamps",
    "mlflow/*": "MLflow's store: run ids, start and end times, a timestamp per logged metric",
    "*.stats.json": "the timings of a shard or a model (and a model's MLflow run id), kept apart for that reason",
    ".hms-run.lock": "the process id of the run that holds it",
    ".home/*": "the tools' own caches and settings (matplotlib's font list: paths and times), kept inside runs/ "
               "rather than in the user's home",
    "search/episodes/*.rrd": "Rerun gives every chunk a time-based random id; the MCAP beside it is the "
                             "reproducible record of the same episode",
    "search/shard-*.files.json": "lists the sha256 of its shard's Rerun recordings (the line above)",
}


def run_contents(profile_root: Path) -> dict[str, str]:
    """``{relative path: sha256}`` of every file of a whole run but the inherently varying ones."""
    from fnmatch import fnmatch

    out = {}
    for p in sorted(Path(profile_root).rglob("*")):
        rel = p.relative_to(profile_root).as_posix()
        if p.is_file() and not any(fnmatch(rel, pat) for pat in INHERENTLY_VARYING):
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out
