"""The episode index: one row per search episode of a profile, with its log files.

``runs/<profile>/search/episodes.parquet`` (pandas, pyarrow): ``episode`` (``<house>__<row>__
<column>``, what ``hms replay`` takes), ``house``, ``target``, ``description``, ``row``,
``column``, ``actions``, ``found``, ``passes``, ``bound_hit``, ``logged`` (whether its logs were
written: ``search.log_pairs`` may limit them), ``mcap`` and ``rrd`` (paths relative to
``runs/<profile>/``, empty when not logged) and ``mcap_bytes``, the MCAP file's size. Not the
recording's size: Rerun's random chunk ids compress differently on every write, and the index
has the same bytes on every run of the same profile and seed.
"""

from __future__ import annotations

from pathlib import Path

from hms.core.config import Profile
from hms.core.shards import require_intact, write_record

COLUMNS = ["episode", "house", "target", "description", "row", "column", "actions", "found", "passes", "bound_hit",
           "logged", "mcap", "rrd", "mcap_bytes"]


def log_paths(profile: Profile, house: str, row: str, column: str) -> tuple[Path, Path]:
    """Where an episode's MCAP and RRD files go."""
    d = profile.paths.episodes / house
    return d / f"{row}__{column}.mcap", d / f"{row}__{column}.rrd"


def build_index(profile: Profile, episodes) -> "pd.DataFrame":  # noqa: F821
    """The index of ``episodes`` (the evaluation's DataFrame, one row per episode)."""
    import pandas as pd

    root = profile.paths.root
    rows = []
    for e in episodes.to_dict("records"):
        mcap, rrd = log_paths(profile, e["house"], e["row"], e["column"])
        logged = bool(e.get("logged", False)) and mcap.exists() and rrd.exists()
        rows.append({
            "episode": f"{e['house']}__{e['row']}__{e['column']}", "house": e["house"], "target": e["target"],
            "description": e["description"], "row": e["row"], "column": e["column"], "actions": int(e["actions"]),
            "found": bool(e["found"]), "passes": int(e["passes"]), "bound_hit": bool(e["bound_hit"]), "logged": logged,
            "mcap": mcap.relative_to(root).as_posix() if logged else "",
            "rrd": rrd.relative_to(root).as_posix() if logged else "",
            "mcap_bytes": mcap.stat().st_size if logged else 0,
        })
    return pd.DataFrame(rows, columns=COLUMNS)


def write_index(profile: Profile, df) -> Path:
    import io

    from hms.core.io import atomic_write_bytes

    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    atomic_write_bytes(profile.paths.episode_index, buf.getvalue())
    write_record(profile.paths.episode_index, [], "", "search/episodes")  # search/episodes.files.json
    return profile.paths.episode_index


def read_index(profile: Profile):
    import pandas as pd

    path = profile.paths.episode_index
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: materialise search_episodes first "
                                f"(hms run --profile {profile.name} --select '*search_episodes')")
    require_intact(path, f"rerun search_episodes (hms run --profile {profile.name} --select search_episodes) "
                         "to rewrite it")
    try:
        return pd.read_parquet(path)
    except Exception as e:  # a truncated or foreign file
        raise ValueError(f"{path} is corrupt ({type(e).__name__}); rerun search_episodes to rewrite it") from None
