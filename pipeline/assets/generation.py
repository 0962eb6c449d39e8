"""Stages ``layouts`` and ``physics``: storage layouts sampled from the priors, then settled shelves."""


from dagster import AssetExecutionContext, MaterializeResult, MetadataValue, asset

from hms.houses.fidelity import FIDELITY
from hms.houses.plan import SPLITS, load_houses
from hms.layout.stage import build_layouts
from hms.physics.stage import build_placements
from pipeline.assets import stage_metadata
from pipeline.progress import log_progress
from pipeline.resources import HMSProfile


def _fidelity(profile, stage: str, stats: dict) -> dict:
    """How the stage's houses follow the priors: presence and rooms per container, objects per
    shelf against the paper's (hms.layout.checks.prior_fidelity). From the counts its shards' workers
    took of the houses they wrote (hms.houses.fidelity.fidelity_counts, in ``stats``); the houses are
    read again only when some shard lacks them (written before they were counted)."""
    from hms.houses.fidelity import container_rooms, fidelity_of_stats
    from hms.layout.checks import PAPER_OBJECTS_PER_SHELF, fidelity_markdown, prior_fidelity_of
    from hms.world.priors import load_priors

    counts = fidelity_of_stats(profile, stats)
    if counts is None:
        counts = {}
        for split in SPLITS:
            houses = load_houses(profile, stage, split)
            shelves = [s for h in houses for _, s in h.shelves()]
            counts[split] = {"houses": len(houses), "shelves": len(shelves),
                             "objects": sum(len(s.objects) for s in shelves), "rooms": container_rooms(houses)}
    fid = {split: prior_fidelity_of(c["houses"], c["rooms"], load_priors(profile, split))
           for split, c in counts.items() if c["houses"]}
    outside = sorted(f"{sp}/{k}" for sp, f in fid.items() for k, v in f.items() if not v.get("within_ci95", True))
    meta = {"priors_fidelity": MetadataValue.md(fidelity_markdown(fid)),
            "containers_outside_ci95": MetadataValue.json(outside)}
    shelves, objects = sum(c["shelves"] for c in counts.values()), sum(c["objects"] for c in counts.values())
    if shelves:
        meta["objects_per_shelf_mean"] = round(objects / shelves, 2)
        meta["objects_per_shelf_paper"] = PAPER_OBJECTS_PER_SHELF
    return meta


def _category_table(s: dict) -> str:
    """Markdown: per category, how often objects failed verification (and were resampled) or were lost."""
    cats = sorted({k.split("/")[1] for k in s if k.startswith("category/")})
    rows = ["| category | objects | failed verification | lost (no footprint / dropped) |", "| --- | ---: | ---: | ---: |"]
    for c in cats:
        n = max(1, s.get(f"category/{c}/objects", 0))
        rows.append(f"| {c} | {int(n)} | {s.get(f'category/{c}/failed', 0) / n:.1%} | {s.get(f'category/{c}/lost', 0) / n:.1%} |")
    return "\n".join(rows)


@asset(
    group_name="layouts",
    deps=["object_library"],
    description="Rooms, containers, shelves and the objects on each shelf, sampled from the storage priors "
    "(train houses from train priors, test houses from test priors).",
)
def storage_layouts(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    result = build_layouts(profile, progress=log_progress(context, "storage_layouts"))
    s = result.stats
    houses = max(1, s.get("houses", 0))
    meta = stage_metadata(profile, "layouts", result)
    if s:  # summed over all shards, reused ones included (their stats files)
        meta.update(
            {
                "houses": int(s.get("houses", 0)),
                "rooms_per_house": round(s.get("rooms", 0) / houses, 2),
                "containers_per_house": round(s.get("containers", 0) / houses, 2),
                "shelves_per_house": round(s.get("shelves", 0) / houses, 2),
                "objects_per_house": round(s.get("objects", 0) / houses, 2),
                "sampling_events": MetadataValue.json(
                    {k: int(v) for k, v in sorted(s.items())
                     if k not in ("houses", "rooms", "containers", "shelves", "objects") and not k.startswith(FIDELITY)}
                ),
                "objects_asked_per_shelf": round(s.get("objects_asked", 0) / max(1, s.get("shelves", 0)), 2),
            }
        )
    meta.update(_fidelity(profile, "layouts", s))
    return MaterializeResult(metadata=meta)


@asset(
    group_name="physics",
    deps=["storage_layouts"],
    description="Every shelf's objects placed in stable poses on free footprints and settled with pybullet; "
    "verified (on shelf, no penetration deeper than 1 mm, at rest), failures resampled.",
)
def object_placements(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    result = build_placements(profile, progress=log_progress(context, "object_placements"))
    s = result.stats
    meta = stage_metadata(profile, "placements", result)
    if s:
        shelves = max(1, s.get("shelves", 0))
        objects = max(1, s.get("objects", 0))
        failed_first = sum(v for k, v in s.items() if k.startswith("failed_"))
        meta.update(
            {
                "shelves": int(s.get("shelves", 0)),
                "objects_settled": int(s.get("settled", 0)),
                "settle_ms_per_shelf": round(1000 * s.get("settle_seconds", 0) / shelves, 1),
                "failed_verification_rate": round(failed_first / objects, 4),
                "no_free_footprint_rate": round(s.get("no_free_footprint", 0) / objects, 4),
                "dropped_rate": round(s.get("dropped", 0) / objects, 4),
                "outcomes": MetadataValue.json({k: int(v) for k, v in sorted(s.items()) if k != "settle_seconds"
                                                and not k.startswith(("category/", FIDELITY))}),
                "per_category": MetadataValue.md(_category_table(s)),
                "shelves_refit_smaller": int(s.get("shelf_refit", 0)),
                "shelves_dropped_below_minimum": int(s.get("shelves_dropped_below_minimum", 0)),
            }
        )
    meta.update(_fidelity(profile, "placements", s))
    return MaterializeResult(metadata=meta)
