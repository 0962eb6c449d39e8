"""Stage ``search``: every container x object policy pair searched on every test scene graph, then Table II."""

from dagster import (
    AssetCheckResult,
    AssetCheckSeverity,
    AssetExecutionContext,
    MaterializeResult,
    MetadataValue,
    asset,
    asset_check,
)

from hms.search.stage import build_profile_table2, evaluate_search
from hms.search.table2 import table2_markdown
from pipeline.assets.dataset import _png_markdown
from pipeline.progress import log_progress
from pipeline.resources import HMSProfile


@asset(
    group_name="search",
    deps=["trained_models"],
    description="Hierarchical mechanical search on every test scene graph with every container x object policy "
    "pair (greedy multi-pass DFS, skip thresholds from 0.1), sharded; each episode's actions and scores under "
    "runs/<profile>/search/, Figure 5 examples beside them.",
)
def search_episodes(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    s = evaluate_search(profile, progress=log_progress(context, "search_episodes"))
    slow = sorted(s.seconds_per_pair.items(), key=lambda kv: -kv[1])
    rows = ["| pair | seconds (all test graphs) |", "| --- | ---: |"] + [f"| {p} | {t:.2f} |" for p, t in slow]
    meta = {
        "profile": profile.name,
        "shards_run": len(s.result.ran),
        "shards_reused": len(s.result.reused),
        "seconds": round(s.result.seconds, 2),
        "episodes": s.episodes,
        "found": s.found,
        "bound_hits": s.bound_hits,
        "seconds_per_pair": MetadataValue.md("\n".join(rows)),
        "skipped_policies": MetadataValue.json({p: why for p, why in s.skipped}),
        "path": MetadataValue.path(str(profile.paths.search)),
    }
    for k, ex in enumerate(s.examples[:4]):
        meta[f"figure5_example_{k}"] = _png_markdown(ex, f"Figure 5 example: {ex.stem.removeprefix('example_')}")
    if s.bound_hits:
        context.log.warning(f"search_episodes: {s.bound_hits} episode(s) stopped at search.max_actions "
                            f"= {profile.search.max_actions} without the target")
    return MaterializeResult(metadata=meta)


@asset(
    group_name="search",
    deps=["search_episodes"],
    description="Table II: mean actions to find the target per container x object policy pair over the test split, "
    "with 95% bootstrap intervals and success rates, beside the paper's; Figure 4 (found within x actions). "
    "CSV, Markdown and LaTeX under runs/<profile>/tables/.",
)
def table2(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    df, paths = build_profile_table2(profile)
    return MaterializeResult(metadata={
        "profile": profile.name,
        "table2": MetadataValue.md(table2_markdown(df)),
        "pairs": len(df),
        "figure4": _png_markdown(paths["figure4"], "Figure 4: share of searches that found the target within x actions"),
        "path": MetadataValue.path(str(paths["md"])),
    })


@asset_check(asset="search_episodes", name="files_intact", description="Every file of the search stage (episode "
             "shards, episode logs, Figure 5 examples, the episode index) exists with the sha256 its shard's record lists; a missing or "
             "corrupt file is named, and a plain rerun regenerates exactly its shard.")
def search_files_intact(hms: HMSProfile) -> AssetCheckResult:
    from hms.core.shards import verify_record, verify_shards
    from hms.search.evaluate import search_shards

    profile = hms.load()
    hint = f"rerun search_episodes (hms run --profile {profile.name} --select search_episodes)"
    problems, summary = verify_shards(search_shards(profile, verify_models=False), f"{hint} to regenerate its shard")
    problems += [f"{p}: {hint} to rewrite it" for p in verify_record(profile.paths.episode_index)]
    return AssetCheckResult(passed=not problems, severity=AssetCheckSeverity.ERROR, metadata={
        "problems": len(problems),
        "first_problems": MetadataValue.md("\n".join(f"- {p}" for p in problems[:20]) or "none"),
        "summary": MetadataValue.json(summary)})
