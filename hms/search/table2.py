"""Table II: the mean number of actions to find the target, per container x object policy pair.

One episode per test scene graph and pair (the graph's held-out target, hidden at the start).
An action is a room entered, a container opened, a shelf looked at or an object removed
(:mod:`hms.search.env`). Per pair: the mean over episodes with its 95% percentile bootstrap
interval (test graphs resampled with replacement), the share of episodes that found the target
(an episode stopped by ``search.max_actions`` counts its actions and is not found), and the
paper's number where it has one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hms.core.config import Profile

#: Table II's rows in the paper's results file (``assets/paper_results.yaml``), by our names
PAPER_ROW = {"oracle": "oracle", "random": "random", "word_vector": "word_vector", "most_likely": "most_likely",
             "hms": "hms"}


def paper_table2() -> dict[tuple[str, str], float]:
    """The paper's Table II as {(row, column): mean actions}."""
    import yaml

    from hms.core.paths import assets_dir

    t = yaml.safe_load((assets_dir() / "paper_results.yaml").read_text())["table2_actions"]
    return {(r, c): float(v) for r, vals in t["rows"].items() for c, v in zip(t["columns"], vals)}


def bootstrap_mean(values: np.ndarray, seed: int, resamples: int) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean."""
    if len(values) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(resamples, len(values)))
    lo, hi = np.percentile(values[idx].mean(1), [2.5, 97.5])
    return float(lo), float(hi)


def build_table2(episodes, rows: list[str], columns: list[str], seed: int = 0, resamples: int = 1000):
    """Table II in long form (one row per pair) as a pandas DataFrame."""
    import pandas as pd

    paper = paper_table2()
    out = []
    for ri, row in enumerate(rows):
        for ci, col in enumerate(columns):
            e = episodes[(episodes["row"] == row) & (episodes["column"] == col)]
            a = e["actions"].to_numpy(dtype=np.float64)
            lo, hi = bootstrap_mean(a, seed + 1000 * ri + ci, resamples)
            counts = pd.DataFrame(list(e["counts"])) if len(e) else pd.DataFrame()
            out.append({
                "row": row, "column": col, "episodes": len(e),
                "mean_actions": float(a.mean()) if len(a) else float("nan"), "ci_low": lo, "ci_high": hi,
                "median_actions": float(np.median(a)) if len(a) else float("nan"),
                "success_rate": float(e["found"].mean()) if len(e) else float("nan"),
                "bound_hits": int(e["bound_hit"].sum()) if len(e) else 0,
                "mean_removals": float(counts["remove_object"].mean()) if len(counts) else float("nan"),
                "mean_shelves_looked": float(counts["look_shelf"].mean()) if len(counts) else float("nan"),
                "paper": paper.get((PAPER_ROW.get(row, ""), col)),
                "in_paper": (PAPER_ROW.get(row, ""), col) in paper,
            })
    return pd.DataFrame(out)


def _cell(r) -> str:
    if r["mean_actions"] != r["mean_actions"]:
        return ""
    s = f"{r['mean_actions']:.1f} ({r['ci_low']:.1f}-{r['ci_high']:.1f})"
    if r["paper"] is not None and r["paper"] == r["paper"]:
        s += f" [{r['paper']:g}]"
    if r["success_rate"] < 1:
        s += f" {100 * r['success_rate']:.0f}% found"
    return s


def table2_markdown(df) -> str:
    """Rows: container policies; columns: object policies. Cells: mean actions (95% CI) [paper]."""
    rows = list(dict.fromkeys(df["row"]))
    cols = list(dict.fromkeys(df["column"]))
    by = {(r["row"], r["column"]): r for r in df.to_dict("records")}
    lines = ["| container \\ object | " + " | ".join(cols) + " |", "| --- |" + " ---: |" * len(cols)]
    for row in rows:
        lines.append(f"| {row} | " + " | ".join(_cell(by[(row, c)]) if (row, c) in by else "" for c in cols) + " |")
    n = int(df["episodes"].max()) if len(df) else 0
    lines.append("")
    lines.append(f"Mean actions over {n} test scene graphs (95% bootstrap CI over graphs) [the paper's Table II]; "
                 "a cell says how many searches found the target when not all did.")
    return "\n".join(lines)


def table2_latex(df, profile: str) -> str:
    pivot = df.pivot(index="row", columns="column", values="mean_actions")
    pivot = pivot.loc[list(dict.fromkeys(df["row"])), list(dict.fromkeys(df["column"]))]
    return pivot.to_latex(float_format="%.1f", na_rep="--", escape=True,
                          caption=f"Table II on the {profile} profile: mean actions to find the target "
                                  "(rows: container policy, columns: object policy)", label="tab:table2")


def write_table2(profile: Profile, df) -> dict[str, Path]:
    """CSV (long form), Markdown and LaTeX under ``runs/<profile>/tables/``."""
    from hms.core.io import write_table_files

    return write_table_files(profile.paths.tables, "table2", df.to_csv(index=False),
                             f"# Table II ({profile.name})\n\n" + table2_markdown(df) + "\n",
                             table2_latex(df, profile.name))
