"""Asset checks: the data invariants of each stage, recomputed from the files."""


from dagster import AssetCheckResult, AssetCheckSeverity, MetadataValue, asset_check

from hms.houses.plan import SPLITS, load_houses
from hms.layout.checks import check_layouts
from hms.objects.checks import check_library
from hms.objects.stage import load_library
from hms.physics.checks import check_placements
from hms.world.priors import load_priors
from pipeline.resources import HMSProfile

MAX_LISTED = 20


def _result(problems: list[str], summary: dict) -> AssetCheckResult:
    return AssetCheckResult(
        passed=not problems,
        severity=AssetCheckSeverity.ERROR,
        metadata={
            "problems": len(problems),
            "first_problems": MetadataValue.md("\n".join(f"- {p}" for p in problems[:MAX_LISTED]) or "none"),
            "summary": MetadataValue.json(summary),
        },
    )


def _per_split(check) -> tuple[list[str], dict]:
    """``check(split) -> (problems, summary)`` over both splits: problems pooled, summaries by split."""
    problems, summary = [], {}
    for split in SPLITS:
        p, summary[split] = check(split)
        problems += p
    return problems, summary


#: from this many houses (both splits) a check that reads the houses runs in a process of its own
#: (hms.core.forkserver.in_worker), so that ``hms run``'s process, which lives through every stage,
#: does not keep the memory they leave behind; below, in this process (the ci profile's 6 houses)
WORKER_MIN_HOUSES = 20


def run_apart(fn, profile):
    """``fn(profile)``: in a process of its own from :data:`WORKER_MIN_HOUSES` houses, else here
    (the house checks; the dataset asset's candidate counts)."""
    g = profile.generation
    if g.train_graphs + g.test_graphs >= WORKER_MIN_HOUSES:
        from hms.core.forkserver import in_worker

        return in_worker(fn, profile)
    return fn(profile)


@asset_check(asset="object_library", description="Every prior category has models (real-mesh catalogue: all 26 "
             "categories with >= 5 distinct models, >= 150 models); every model has a description no other model "
             "has, its files, stable poses summing to 1, and a collision mesh that pybullet loads.")
def library_complete(hms: HMSProfile) -> AssetCheckResult:
    profile = hms.load()
    cats = set().union(*(load_priors(profile, s).categories() for s in SPLITS))
    real = profile.objects.source == "catalogue"
    return _result(*check_library(load_library(profile), cats, min_per_category=5 if real else 1,
                                  min_models=150 if real else 1))


def _layout_rules(profile, houses, split, library):
    """check_layouts with the split's priors (presence and rooms) and, in test houses, the
    held-out models (at most once a house)."""
    from hms.objects.held_out import held_out_set

    return check_layouts(houses, profile, split, priors=load_priors(profile, split),
                         held_out=held_out_set(library, profile))


@asset_check(asset="storage_layouts", description="House counts per split; 1-2 categories and 4-15 objects per shelf; "
             "objects only of their shelf's categories; no model twice on a shelf, a held-out model at most once in a "
             "test house; no empty container or room; container presence and rooms as the priors say (binomial and "
             "chi-square tests, p >= 0.001; 95% intervals in the summary).")
def layouts_valid(hms: HMSProfile) -> AssetCheckResult:
    return _result(*run_apart(_layouts_problems, hms.load()))


def _layouts_problems(profile) -> tuple[list[str], dict]:
    library = load_library(profile)
    return _per_split(lambda split: _layout_rules(profile, load_houses(profile, "layouts", split), split, library))


AT_REST_SHELVES = 30  # per split: 1 s of simulation each, ~50 ms a shelf
#: from this many houses (both splits) the per-shelf work of a check is shared out over the
#: profile's worker processes (hms.houses.pool.ShelfPool); below, starting them costs more than it saves
POOL_MIN_HOUSES = 20


def _shelf_pool(profile, library):
    from hms.houses.pool import ShelfPool

    g = profile.generation
    return ShelfPool(profile.worker_count() if g.train_graphs + g.test_graphs >= POOL_MIN_HOUSES else 1,
                     library, profile)


@asset_check(asset="object_placements", description="Settled shelves rebuilt in pybullet from the stored poses: every "
             "object inside its shelf, no penetration deeper than max_penetration, at rest; on every shelf every "
             "object carried (on the board or on objects below it, its weight over its contacts) and no pile higher "
             "than max_pile (from the hulls at the stored poses); on a sample of shelves every object still within "
             "5 mm and 5 degrees of its stored pose after 1 s of simulation; layout invariants still hold.")
def placements_verified(hms: HMSProfile) -> AssetCheckResult:
    return _result(*run_apart(_placements_problems, hms.load()))


def _placements_problems(profile) -> tuple[list[str], dict]:
    from hms.physics.checks import check_at_rest, check_supports

    library = load_library(profile)

    def check(split):
        houses = load_houses(profile, "placements", split)
        p1, s1 = _layout_rules(profile, houses, split, library)
        p2, s2 = check_placements(houses, library, profile, max_shelves=400, pool=pool)
        p3, s3 = check_supports(houses, library, profile, pool=pool)
        p4, s4 = check_at_rest(houses, library, profile, max_shelves=AT_REST_SHELVES, pool=pool)
        return p1 + p2 + p3 + p4, {**s1, **s2, "supports": s3, "at_rest": s4}

    with _shelf_pool(profile, library) as pool:
        return _per_split(check)


@asset_check(asset="renders", description="Stored visibilities equal visible pixels in the layer composite / pixels "
             "alone; detected iff visibility >= min_visible; every detection has a crop; boxes inside the image; stored "
             "removal sequences replay (a sample of shelves). On every shelf every object has pixels, is not kept below "
             "the detector's threshold by the carcass alone, has a feasible removal sequence, and its rendered depth "
             "lies within its collision hull's depth range (1.5 mm).")
def visibility_consistent(hms: HMSProfile) -> AssetCheckResult:
    return _result(*run_apart(_visibility_problems, hms.load()))


def _visibility_problems(profile) -> tuple[list[str], dict]:
    from hms.vision.checks import check_observations, check_renders

    library = load_library(profile)

    def check(split):
        houses = load_houses(profile, "renders", split)
        p1, s1 = check_renders(houses, profile)
        p2, s2 = check_observations(houses, library, profile, pool=pool)
        return p1 + p2, {**s1, "every_shelf": s2}

    with _shelf_pool(profile, library) as pool:
        return _per_split(check)


@asset_check(asset="dataset_split", description="Held-out objects are never training targets; every target is "
             "hidden at the start, can be uncovered by a feasible removal sequence and is the only object of its "
             "model and description in its house; every test graph names such a held-out target.")
def split_rules(hms: HMSProfile) -> AssetCheckResult:
    return _result(*run_apart(_split_problems, hms.load()))


def _split_problems(profile) -> tuple[list[str], dict]:
    from hms.dataset.checks import check_split
    from hms.dataset.stage import load_dataset
    from hms.objects.held_out import held_out_set

    held = held_out_set(load_library(profile), profile)
    houses = {split: load_dataset(profile, split) for split in SPLITS}
    return check_split(houses, held, profile.detector.min_visible)


def check_files(profile, stage: str) -> tuple[list[str], dict]:
    """Every file of a generation stage against its records, by the stage's own check
    (``check_files`` in its subpackage's ``checks``): (problems, summary)."""
    from hms.dataset import checks as dataset
    from hms.layout import checks as layout
    from hms.objects import checks as objects
    from hms.physics import checks as physics
    from hms.vision import checks as vision

    by_stage = {"objects": objects, "layouts": layout, "placements": physics, "renders": vision, "dataset": dataset}
    return by_stage[stage].check_files(profile)


def _files_check(asset: str, stage: str):
    """An asset check that every file the stage wrote has the bytes its shard's record lists."""

    @asset_check(asset=asset, name="files_intact", description=f"Every file of the {stage} stage (all of them, "
                 "not a sample) exists with the sha256 its shard's record lists; a missing or corrupt file is named, "
                 "and a plain rerun regenerates exactly its shard.")
    def files_intact(hms: HMSProfile) -> AssetCheckResult:
        return _result(*check_files(hms.load(), stage))

    files_intact.__name__ = f"{stage}_files_intact"
    return files_intact


FILE_CHECKS = [_files_check(a, s) for a, s in (("object_library", "objects"), ("storage_layouts", "layouts"),
                                                ("object_placements", "placements"), ("renders", "renders"),
                                                ("dataset_split", "dataset"))]


@asset_check(asset="trained_models", name="files_intact", description="Every model's record, checkpoint and their "
             "record of bytes (models/<name>.files.json: sha256 of each, made from the current model config, schedule "
             "and dataset), and every feature cache (text vectors, pooled crop features) against its own record; a "
             "missing, edited or corrupt file is named, and a plain rerun trains again exactly those models (to the "
             "same bytes) and recomputes exactly those caches.")
def models_files_intact(hms: HMSProfile) -> AssetCheckResult:
    from hms.learning.stage import check_models

    return _result(*check_models(hms.load()))


def _table_check(asset: str, stem: str, what: str):
    """An asset check that a table's files have the bytes ``tables/<stem>.files.json`` lists."""

    @asset_check(asset=asset, name="files_intact", description=f"Every file of {what} exists with the sha256 that "
                 f"tables/{stem}.files.json lists; an edited or missing file is named, and a plain rerun writes it again.")
    def files_intact(hms: HMSProfile) -> AssetCheckResult:
        from hms.learning.stage import check_table

        return _result(*check_table(hms.load(), stem, asset))

    files_intact.__name__ = f"{asset}_files_intact"
    return files_intact


TABLE_CHECKS = [_table_check("table1", "table1", "Table I (CSV, Markdown, LaTeX)"),
                _table_check("table2", "table2", "Table II (CSV, Markdown, LaTeX) and Figure 4"),
                _table_check("paper_tables", "tables", "tables.md (both tables)")]
