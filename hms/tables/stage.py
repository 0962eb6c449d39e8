"""Both of the paper's tables regenerated from the profile's data, in one place.

Table I from the trained models' records and the baselines (:func:`hms.learning.stage.
build_table1`), Table II from the evaluation's episodes (:func:`hms.search.stage.
build_profile_table2`); written as CSV, Markdown and LaTeX under ``runs/<profile>/tables/``,
with ``tables.md`` holding both (what ``hms tables`` prints).
"""

from __future__ import annotations

from pathlib import Path

from hms.core.config import Profile
from hms.core.io import atomic_write_text
from hms.core.shards import write_record


def regenerate_tables(profile: Profile) -> tuple[str, str, dict[str, Path]]:
    """(Table I Markdown, Table II Markdown, every file written)."""
    from hms.learning.stage import build_table1, load_records, table_markdown, write_table1
    from hms.search.stage import build_profile_table2
    from hms.search.table2 import table2_markdown

    t1 = build_table1(profile, load_records(profile))
    paths = {f"table1_{k}": v for k, v in write_table1(profile, t1).items()}
    t2, p2 = build_profile_table2(profile)
    paths |= {(k if k == "figure4" else f"table2_{k}"): v for k, v in p2.items()}
    md1, md2 = table_markdown(t1), table2_markdown(t2)
    both = profile.paths.tables / "tables.md"
    atomic_write_text(both, f"# The paper's tables on the {profile.name} profile\n\n"
                            "## Table I: classification accuracy (%) on the test split\n\n" + md1 + "\n\n"
                            "## Table II: mean actions to find the target\n\n" + md2 + "\n\n"
                            "Figure 4: `figure4.png` beside this file; Figure 5 examples: `../search/figures/`.\n")
    paths["tables"] = both
    write_record(both, [], "", "tables/tables")  # tables/tables.files.json
    return md1, md2, paths
