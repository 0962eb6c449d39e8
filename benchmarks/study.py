"""The reproduction study (issue 19): the ``study`` profile once per setting, and its summary.

    python benchmarks/study.py [--settings default,authors] [--base study|paper] [--summary-only]

A *setting* is the ``study`` profile with some options changed (``SETTINGS``): each of the
authors' choices alone, the text-channel bound, and the authors' four together. Each runs as its
own profile, ``study_<setting>`` (written to ``runs/study_profiles/``, outputs under
``runs/study_<setting>/``), with ``hms run``, one after the other. A setting whose run has
finished is not run again (``hms run`` reuses every stage). Then the summary: per setting, Table
I's learned rows as the mean and the spread (min-max) of the three training seeds the profile
trains side by side, and the non-learned and ceiling rows; Table II's rows the same. Printed as
Markdown and written to ``runs/study_summary.md``.

``--base paper``: a setting on the ``paper`` profile instead (``paper_<setting>``, under
``runs/paper_<setting>/``): the paper's data size and schedule, one training seed of HMS and of
its no-image ablation (the study's learned rows; each row then has its 95% interval over test
graphs instead of a seed spread), and the study's Table II rows and columns. Its summary goes to
``runs/paper_settings_summary.md``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]

#: setting -> the options it changes (dotted keys of the profile); each of the authors' choices
#: alone, the text bound, and the authors' four together
SETTINGS: dict[str, dict[str, object]] = {
    "default": {},
    "category_once": {"generation.category_once_per_house": True},
    "closeup": {"render.crops": "closeup"},
    "carried": {"search.thresholds": "carried"},
    "resolution_640": {"render.width": 640, "render.height": 480},
    "target_category": {"training.models.*.target_text": "category"},
    "authors": {"generation.category_once_per_house": True, "render.crops": "closeup",
                "search.thresholds": "carried", "render.width": 640, "render.height": 480},
}
#: the three seeds of each learned row (the study profile's model names)
SEEDS = {"hms": ("hms", "hms_seed1", "hms_seed2"),
         "hms_no_object_image": ("hms_no_object_image", "hms_no_object_image_seed1", "hms_no_object_image_seed2")}


#: the bases a setting runs on
BASES = ("study", "paper")


def setting_profile(setting: str, out_dir: Path | None = None, base: str = "study") -> Path:
    """The profile file of ``setting``: the ``base`` profile with its options, named
    <base>_<setting>, in ``out_dir`` (default ``runs/study_profiles``). On ``paper``: its models
    are the study's learned rows with one seed, its search the study's rows and columns."""
    study = yaml.safe_load((ROOT / "assets" / "profiles" / "study.yaml").read_text())
    data = study if base == "study" else yaml.safe_load((ROOT / "assets" / "profiles" / f"{base}.yaml").read_text())
    if base != "study":
        data.setdefault("training", {})["models"] = {row: study["training"]["models"][row] for row in SEEDS}
        rows = [r for r in study["search"]["container_policies"] if r not in SEEDS["hms"][1:]]
        data["search"] = {**data.get("search", {}), "container_policies": rows,
                          "object_policies": study["search"]["object_policies"], "log_pairs": ["oracle x oracle"]}
    data["name"] = f"{base}_{setting}"
    for key, value in SETTINGS[setting].items():
        *path, last = key.split(".")
        nodes = [data]
        for part in path:
            nodes = [n.setdefault(k, {}) for n in nodes for k in (n if part == "*" else [part])]
        for n in nodes:
            n[last] = value
    out = (out_dir or ROOT / "runs" / "study_profiles") / f"{data['name']}.yaml"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def run_setting(setting: str, base: str = "study") -> float:
    hms = Path(sys.executable).with_name("hms")
    t0 = time.time()
    proc = subprocess.run([str(hms), "run", "--profile", str(setting_profile(setting, base=base))], cwd=ROOT)
    if proc.returncode != 0:
        sys.exit(f"study: setting {setting} failed (exit {proc.returncode})")
    return time.time() - t0


def _seeds(values: list[float]) -> str:
    mean = sum(values) / len(values)
    return f"{mean:.1f} ({min(values):.1f}-{max(values):.1f})"


def summary(settings: list[str], base: str = "study") -> str:
    import pandas as pd

    lines = []
    for setting in settings:
        tables = ROOT / "runs" / f"{base}_{setting}" / "tables"
        if not (tables / "table1.csv").exists():
            continue
        t1 = pd.read_csv(tables / "table1.csv").set_index("row")
        t2 = pd.read_csv(tables / "table2.csv")
        opts = ", ".join(f"`{k}: {v}`" for k, v in SETTINGS[setting].items()) or "the study profile as it is"
        lines += [f"### {base}: {setting} ({opts})", "", "Table I, accuracy %: learned rows the mean (min-max) of "
                  "their seeds (one seed: its 95% CI); the others with their 95% CI", "",
                  "| row | container | object |", "| --- | ---: | ---: |"]
        for row, names in SEEDS.items():
            have = [n for n in names if n in t1.index]
            if len(have) == 1:  # one seed: its interval over test graphs
                r = t1.loc[have[0]]
                c, o = (f"{v:.1f} ({ci})" if v == v else "" for v, ci in ((r.container, r.container_ci95),
                                                                          (r.object, r.object_ci95)))
                lines.append(f"| {row} (seeds: 1) | {c} | {o} |")
                continue
            c = [float(t1.loc[n, "container"]) for n in have if t1.loc[n, "container"] == t1.loc[n, "container"]]
            o = [float(t1.loc[n, "object"]) for n in have if t1.loc[n, "object"] == t1.loc[n, "object"]]
            lines.append(f"| {row} (seeds: {len(have)}) | {_seeds(c) if c else ''} | {_seeds(o) if o else ''} |")
        for row in t1.index:
            if row in {n for ns in SEEDS.values() for n in ns}:
                continue
            r = t1.loc[row]

            def cell(v, ci):
                return "" if v != v else f"{v:.1f} ({ci})"
            lines.append(f"| {row} | {cell(r.container, r.container_ci95)} | {cell(r.object, r.object_ci95)} |")
        cols = [c for c in ("oracle", "largest", "hms") if c in set(t2["column"])]
        seeded = len(set(SEEDS["hms"]) & set(t2["row"])) > 1
        lines += ["", "Table II, mean actions: " + ("the hms row the mean (min-max) of its seeds, the others"
                                                    if seeded else "every row") + " with their 95% CI",
                  "", "| container \\ object | " + " | ".join(cols) + " |", "| --- |" + " ---: |" * len(cols)]
        for row in [r for r in dict.fromkeys(t2["row"]) if r not in SEEDS["hms"][1:]]:
            cells = []
            for col in cols:
                if row == "hms" and seeded:
                    v = [float(t2[(t2.row == n) & (t2.column == col)]["mean_actions"].iloc[0])
                         for n in SEEDS["hms"] if ((t2.row == n) & (t2.column == col)).any()]
                    cells.append(_seeds(v) if v else "")
                else:
                    g = t2[(t2.row == row) & (t2.column == col)]
                    cells.append(f"{g.mean_actions.iloc[0]:.1f} ({g.ci_low.iloc[0]:.1f}-{g.ci_high.iloc[0]:.1f})"
                                 if len(g) else "")
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--settings", default=",".join(SETTINGS), help="comma-separated, of: " + ", ".join(SETTINGS))
    ap.add_argument("--base", default="study", choices=BASES, help="the profile the settings change (default study)")
    ap.add_argument("--summary-only", action="store_true", help="summarise the finished settings, run nothing")
    args = ap.parse_args()
    settings = [s for s in args.settings.split(",") if s]
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        print(f"study: unknown setting(s) {unknown}; choose from {', '.join(SETTINGS)}", file=sys.stderr)
        sys.exit(2)
    if not args.summary_only:
        for s in settings:
            print(f"study: {s}: {run_setting(s, args.base) / 60:.1f} min", flush=True)
    text = summary(settings, args.base)
    out = ROOT / "runs" / ("study_summary.md" if args.base == "study" else f"{args.base}_settings_summary.md")
    out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
