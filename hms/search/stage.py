"""The search stage and Table II as plain functions (the Dagster assets call these).

Files (under ``runs/<profile>/``):
    search/            the episodes (see :mod:`hms.search.evaluate`), Figure 5 examples
    tables/table2.{csv,md,tex}
    tables/figure4.png the share of searches that found the target within x actions
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from hms.core.config import Profile
from hms.core.shards import StageResult, write_record
from hms.search.evaluate import load_episodes, plan_pairs, run_evaluation
from hms.search.table2 import build_table2, write_table2


@dataclass
class SearchSummary:
    """What the evaluation did, for the assets' metadata."""

    result: StageResult
    episodes: int
    found: int
    bound_hits: int
    seconds_per_pair: dict[str, float] = field(default_factory=dict)  # "row x column" -> seconds
    skipped: list[tuple[str, str]] = field(default_factory=list)
    examples: list[Path] = field(default_factory=list)


def evaluate_search(profile: Profile, progress: Callable[[int, int, str], None] | None = None) -> SearchSummary:
    """Every policy pair on every test graph (reusing intact shards)."""
    plan = plan_pairs(profile)
    result = run_evaluation(profile, progress)
    st = result.stats
    per_pair = {f"{r} x {c}": round(st.get(f"seconds/{r}/{c}", 0.0), 3) for r, c in plan.pairs}
    examples = sorted((profile.paths.search / "figures").glob("example_*.png"))
    return SearchSummary(result, int(st.get("episodes", 0)), int(st.get("found", 0)), int(st.get("bound_hit", 0)),
                         per_pair, list(plan.skipped), examples)


def build_profile_table2(profile: Profile):
    """Table II of the profile's episodes (DataFrame), its files and Figure 4."""
    from hms.search.figures import figure4

    plan = plan_pairs(profile)
    episodes = load_episodes(profile)
    df = build_table2(episodes, list(plan.rows), list(plan.columns), profile.search.seed, profile.search.bootstrap)
    paths = write_table2(profile, df)
    paths["figure4"] = figure4(episodes, list(plan.rows), list(plan.columns), profile.paths.tables / "figure4.png",
                               f"Found within x actions ({profile.name}, {episodes['house'].nunique()} test graphs)")
    write_record(paths["csv"], paths.values(), "", "tables/table2")  # tables/table2.files.json
    return df, paths
